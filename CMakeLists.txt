cmake_minimum_required(VERSION 3.16)
project(ll3d_aligner CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
add_compile_options(-Wall -Wextra)

find_package(catkin REQUIRED COMPONENTS
  roscpp nodelet pluginlib sensor_msgs geometry_msgs nav_msgs std_srvs visualization_msgs
  diagnostic_updater tf2 tf2_ros tf2_eigen rosbag)
find_package(Eigen3 REQUIRED)

catkin_package(
  INCLUDE_DIRS include
  LIBRARIES ll3d_aligner_core
  CATKIN_DEPENDS roscpp nodelet sensor_msgs geometry_msgs tf2_ros
  DEPENDS EIGEN3)

# ---- ROS-free core: Eigen only (no catkin include directories on purpose) ----
add_library(ll3d_aligner_core STATIC
  src/core/closed_form.cpp
  src/core/voxel_grid.cpp
  src/core/aligner.cpp
  src/core/tracker.cpp)
target_include_directories(ll3d_aligner_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> ${EIGEN3_INCLUDE_DIRS})

# ---- ROS-free simulator (tests, benchmarks, sample drive) ----
add_library(ll3d_aligner_sim STATIC src/sim/scene.cpp src/sim/drive.cpp src/io/kitti_bin.cpp)
target_link_libraries(ll3d_aligner_sim PUBLIC ll3d_aligner_core)
target_compile_definitions(ll3d_aligner_sim PRIVATE
  LL3D_SHARED_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/../shared/data")

# ---- benchmarks (print figures; not tests) ----
add_executable(ll3d_bench_core benchmarks/bench_core.cpp)
target_link_libraries(ll3d_bench_core ll3d_aligner_core ll3d_aligner_sim)

install(TARGETS ll3d_aligner_core ll3d_aligner_sim
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION})
install(TARGETS ll3d_bench_core RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY include/ DESTINATION ${CATKIN_GLOBAL_INCLUDE_DESTINATION})

# ---- tests ----
if(CATKIN_ENABLE_TESTING)
  # catkin links GTest::gtest only; the tests use gtest's main.
  function(ll3d_add_gtest name)
    catkin_add_gtest(${name} test/${name}.cpp)
    target_link_libraries(${name} ${ARGN} GTest::gtest_main)
  endfunction()
  ll3d_add_gtest(test_closed_form ll3d_aligner_core)
  ll3d_add_gtest(test_voxel_grid ll3d_aligner_core ll3d_aligner_sim)
  ll3d_add_gtest(test_aligner ll3d_aligner_core ll3d_aligner_sim)
  ll3d_add_gtest(test_tracker ll3d_aligner_core ll3d_aligner_sim)
  ll3d_add_gtest(test_sim ll3d_aligner_sim)

  # PCL's CMake config drags in VTK, whose Debian config fails without MPI targets: find the
  # few PCL libraries the test needs directly.
  find_path(PCL_INCLUDE_DIR pcl/point_types.h PATH_SUFFIXES pcl-1.13 pcl-1.12 pcl-1.11 REQUIRED)
  set(LL3D_PCL_LIBS)
  foreach(lib pcl_registration pcl_filters pcl_search pcl_kdtree pcl_sample_consensus pcl_common)
    find_library(${lib}_LIB ${lib} REQUIRED)
    list(APPEND LL3D_PCL_LIBS ${${lib}_LIB})
  endforeach()
  ll3d_add_gtest(test_kitti ll3d_aligner_sim ${LL3D_PCL_LIBS})
  target_include_directories(test_kitti SYSTEM PRIVATE ${PCL_INCLUDE_DIR})
  # GCC reports -Warray-bounds inside PCL's inlined SVD estimation (not our code).
  target_compile_options(test_kitti PRIVATE -Wno-array-bounds)
endif()
