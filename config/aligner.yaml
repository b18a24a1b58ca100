# ll3d_aligner parameters (private to the nodelet). Values equal the in-class defaults of
# GridParams / AlignerParams / TrackerParams (include/ll3d_aligner/core/) and RosSettings
# (include/ll3d_aligner/ros/aligner_ros.hpp); a parameter left out takes that default.
# A bad value stops the nodelet with a ROS_FATAL naming the parameter and its allowed range.

# ---- voxel grid (GridParams) ----
voxel_size: 0.5            # s, voxel edge [m] (> 0); l = sqrt(3)*s is the voxel diagonal (eq. 2)
half_extent_xy: 50.0       # x/y half-width of the box that follows the vehicle [m] (>= voxel_size)
z_min: -20.0               # lower z bound of the volume, grid frame [m]
z_max: 30.0                # upper z bound of the volume, grid frame [m] (z_max - z_min >= voxel_size)
min_points: 5              # points a voxel needs before it may hold a surfel [count] (>= 3)
max_planarity_ratio: 0.1   # surfel valid when lambda0 < ratio * lambda1 [-] (in (0, 1])
max_points_per_voxel: 100  # cap on a voxel's point weight, then moving average [count] (>= min_points)
confirm_sweeps: 10         # a voxel joins the map once a second sweep sees it within this many sweeps, else it is dropped (no trail of phantom surfaces behind moving vehicles) [sweeps] (0..1000; 0 = at once)
surfel_refresh_fraction: 0.1  # refit a voxel's plane once the points since its last fit reach this fraction of its weight [-] (0..1; 0 = every insert)

# ---- ICP (AlignerParams) ----
max_iterations: 50             # closed-form steps per sweep, both stages [count] (1..10000)
translation_tolerance: 1.0e-4  # stop when a step moves T by less than this [m] (> 0) ...
rotation_tolerance: 1.0e-5     # ... and rotates it by less than this [rad] (> 0)
pitch_roll_weight: 10.0        # lambda of eq. 13 [m^2 per point per unit of (1 - zeta)] (>= 0; 0 = off)
max_alignment_points: 10000    # points used for alignment (all are inserted) [count] (>= 0; 0 = all)
coarse_alignment_points: 2500  # ICP starts on this many of them, then continues on all [count] (>= 0; 0 = off)
coarse_tolerance_factor: 3.0   # the coarse stage ends when steps < this x the tolerances (>= 1)
gate_distance: 0.0             # second-stage point-to-surfel gate [m] (>= 0; 0 = no second stage)
accelerate: true               # Besl & McKay accelerated ICP [bool]
subsample_seed: 1              # seed of the deterministic alignment subset [-] (>= 0)
threads: 1                     # threads for the association passes [count] (1..16)

# ---- per-sweep pipeline (TrackerParams) ----
acceleration_noise: 0.5          # motion model: sigma of the acceleration along the cloud's x axis beyond the modelled one [m/s^2] (0.001..100)
acceleration_sigma: 0.0          # ... a modelled acceleration (braking, speeding up): stationary sigma along x (0.2 of it along y, z) [m/s^2] (0..100; 0 = constant velocity)
acceleration_time: 3.0           # ... and how long it persists (Gauss-Markov correlation time) [s] (0.01..1000)
angular_velocity_time: 2.0       # the angular velocity reverts to 0 with this correlation time (a vehicle drives straight unless turning) [s] (0..1000; 0 = constant)
lateral_acceleration_noise: 0.5  # ... along y and z [m/s^2] (0.001..100)
angular_acceleration_noise: 0.5  # ... angular [rad/s^2] (0.0001..100)
lateral_velocity_sigma: 0.5      # vehicle kinematics: velocity along the cloud's y and z is 0 within this [m/s] (0..100; 0 = off)
max_speed: 30.0                  # fastest speed tried when the motion is unknown (start, reset) [m/s] (0..100)
alignment_effective_points: 100.0  # alignment as a measurement: effectively independent points [count] (1..1e7)
alignment_bias: 0.0007           # ... bias along a direction of unit curvature (H/N eigenvalue) [m] (0..1)
alignment_min_sigma: 0.01        # ... floor of the residual sigma [m] (0.0001..1)
odom_velocity_sigma: 0.3         # odometry hint: sigma of its velocity [m/s] (0.0001..100)
odom_angular_velocity_sigma: 0.02  # odometry hint: sigma of its angular velocity [rad/s] (0.00001..10)
fine_search_sigma: 0.15          # above this predicted position sigma the sweep is aligned coarse-to-fine [m] (0..100)
coarse_levels: 3                 # coarse-to-fine levels at most (grids coarsened by 2..2^L) [levels] (0..4; 0 = off)
innovation_gate: 30.0            # reject alignments whose squared Mahalanobis distance from the prediction exceeds this [chi^2, 6 dof] (1..1e6)
min_inlier_fraction: 0.3         # quality gate: |I|/N below this is not inserted [-] (0..1)
min_relative_inlier_fraction: 0.7  # quality gate: |I|/N below this fraction of the recent sweeps' [-] (0..1)
max_residual_rms: 0.15           # quality gate: RMS point-to-surfel distance of the associated points [m] (> 0)
max_gravity_angle: 0.5236        # refuse a gravity direction further than this from the grid's up [rad] (0..pi)
max_consecutive_failures: 10     # rejected sweeps in a row before the grid is rebuilt at the dead-reckoned pose [count] (1..100000)
max_stamp_gap: 1.0               # a longer forward stamp gap is believed when the next sweep follows it [s] (0..3600; 0 = always)
restart_sweeps: 3                # this many sweeps in a row stamped before the last one restart the grid [count] (1..1000)

# ---- ROS (RosSettings) ----
grid_frame: grid               # frame of the grid; tf parent this node publishes [frame id]
gravity_frame: local_utm       # frame whose z is opposite to gravity; "" = no regularizer [frame id]
publish_tf: true               # broadcast grid -> cloud frame (or publish_child_frame) [bool]
publish_child_frame: ""        # "" = cloud frame; else grid -> this frame (root of the cloud's tree) [frame id]
odom_frame: ""                 # "" = constant-velocity prediction; else odometry hint from tf [frame id]
tf_timeout: 0.05               # wait for each tf lookup at most this [s, wall time] (0..10)
path_length: 1000              # poses kept in ~path [count] (1..1000000)
surfels_rate: 1.0              # ~surfels publication rate [Hz] (0..100; 0 = off)
queue_size: 2                  # subscriber queue of metaspin [messages] (1..100)

# ---- map persistence (RosSettings; core/map_io) ----
map_file: ""                   # "" = off; else loaded at start when it exists (refused if corrupt or made with other grid parameters) and written by ~save_map [path; absolute, in an existing directory]
save_map_on_shutdown: false    # also save to map_file when the nodelet is unloaded [bool] (needs map_file)
map_pcd_file: ""               # "" = off; else every save also exports the surfels here as PCD (x y z normal_*) [path] (needs map_file)
