# The PCL peers of the comparison benchmark (benchmarks/peers/run_peers.py, `./run bench`).
# The top-level CMakeLists finds PCL (${PCL_INCLUDE_DIR}, ${LL3D_PCL_LIBS}); normal estimation for
# point-to-plane ICP also needs pcl_features. PCL and Eigen are SYSTEM includes so that -Wall
# -Wextra reports our code only; GCC still reports -Warray-bounds and -Wmaybe-uninitialized in the
# PCL and Eigen code inlined into ours (PCL's SVD estimation and NDT step; test_kitti does the same).
# EXCLUDE_FROM_ALL: PCL's registration templates take over a minute to compile, which `./run test`,
# the sanitizer builds and CI need not pay; run_peers.py builds the target when it runs (so it is
# not installed either: it runs from devel/lib/ll3d_aligner of the build tree).
find_library(pcl_features_LIB pcl_features REQUIRED)
add_executable(ll3d_pcl_peers EXCLUDE_FROM_ALL pcl_peers.cpp)
target_include_directories(ll3d_pcl_peers SYSTEM PRIVATE ${PCL_INCLUDE_DIR} ${EIGEN3_INCLUDE_DIRS})
target_link_libraries(ll3d_pcl_peers ${pcl_features_LIB} ${LL3D_PCL_LIBS})
target_compile_options(ll3d_pcl_peers PRIVATE -Wno-array-bounds -Wno-maybe-uninitialized)
