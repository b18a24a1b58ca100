# The PCL peers of the comparison benchmark (benchmarks/peers/run_peers.py, `./run bench`).
# The top-level CMakeLists finds PCL (${PCL_INCLUDE_DIR}, ${LL3D_PCL_LIBS}); normal estimation for
# point-to-plane ICP also needs pcl_features. PCL and Eigen are SYSTEM includes so that -Wall
# -Wextra reports our code only; GCC still reports -Warray-bounds and -Wmaybe-uninitialized in the
# PCL and Eigen code inlined into ours (PCL's SVD estimation and NDT step; test_kitti does the same).
find_library(pcl_features_LIB pcl_features REQUIRED)
add_executable(ll3d_pcl_peers pcl_peers.cpp)
target_include_directories(ll3d_pcl_peers SYSTEM PRIVATE ${PCL_INCLUDE_DIR} ${EIGEN3_INCLUDE_DIRS})
target_link_libraries(ll3d_pcl_peers ${pcl_features_LIB} ${LL3D_PCL_LIBS})
target_compile_options(ll3d_pcl_peers PRIVATE -Wno-array-bounds -Wno-maybe-uninitialized)
install(TARGETS ll3d_pcl_peers RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
