cmake_minimum_required(VERSION 3.16)
project(ll3d_aligner CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
add_compile_options(-Wall -Wextra)
# The sanitizer build (./run test runs it too): every target of this package under ASan + UBSan,
# at -O1 (ASan's recommendation; GCC compiles the instrumented Eigen code at -O3 two to three
# times slower), without the benchmark and the accuracy tests (test_drives, test_kitti), which
# check figures of the optimized build and would only cost time here.
option(LL3D_SANITIZE "build everything with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
if(LL3D_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_compile_definitions(LL3D_SANITIZED=1)
  add_link_options(-fsanitize=address,undefined)
  set(CMAKE_CXX_FLAGS_RELEASE "-O1 -DNDEBUG")
endif()

find_package(catkin REQUIRED COMPONENTS
  roscpp nodelet pluginlib sensor_msgs geometry_msgs nav_msgs std_srvs visualization_msgs
  diagnostic_updater tf2 tf2_ros tf2_eigen rosbag)
find_package(Eigen3 REQUIRED)
find_package(Threads REQUIRED)

catkin_package(
  INCLUDE_DIRS include
  LIBRARIES ll3d_aligner_core ll3d_aligner_nodelet
  CATKIN_DEPENDS roscpp nodelet sensor_msgs geometry_msgs tf2_ros
  DEPENDS EIGEN3)

# ---- ROS-free core: Eigen only (no catkin include directories on purpose) ----
# The core's sources, once (fuzz/CMakeLists.txt compiles them again, instrumented).
set(LL3D_CORE_SOURCES
  ${PROJECT_SOURCE_DIR}/src/core/closed_form.cpp
  ${PROJECT_SOURCE_DIR}/src/core/voxel_grid.cpp
  ${PROJECT_SOURCE_DIR}/src/core/range_image.cpp
  ${PROJECT_SOURCE_DIR}/src/core/aligner.cpp
  ${PROJECT_SOURCE_DIR}/src/core/motion_model.cpp
  ${PROJECT_SOURCE_DIR}/src/core/tracker.cpp
  ${PROJECT_SOURCE_DIR}/src/core/session.cpp
  ${PROJECT_SOURCE_DIR}/src/core/deskew.cpp
  ${PROJECT_SOURCE_DIR}/src/core/params.cpp
  ${PROJECT_SOURCE_DIR}/src/core/map_io.cpp)
add_library(ll3d_aligner_core STATIC ${LL3D_CORE_SOURCES})
target_include_directories(ll3d_aligner_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
# Eigen as a system header: GCC 12's -Wmaybe-uninitialized false positive in Eigen's
# SelfadjointMatrixVector.h (the 4x4 eigen-solver's tridiagonalization) is not ours to fix.
target_include_directories(ll3d_aligner_core SYSTEM PUBLIC ${EIGEN3_INCLUDE_DIRS})
target_link_libraries(ll3d_aligner_core PUBLIC Threads::Threads)

# ---- ROS-free simulator (tests, benchmarks, sample drive) ----
add_library(ll3d_aligner_sim STATIC src/sim/scene.cpp src/sim/drive.cpp src/io/kitti_bin.cpp)
target_link_libraries(ll3d_aligner_sim PUBLIC ll3d_aligner_core)
target_compile_definitions(ll3d_aligner_sim PRIVATE
  LL3D_SHARED_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/../shared/data")

# PCL (the KITTI test's reference and the peer benchmark): PCL's CMake config drags in VTK, whose
# Debian config fails without MPI targets, so the few PCL libraries needed are found directly.
find_path(PCL_INCLUDE_DIR pcl/point_types.h PATH_SUFFIXES pcl-1.13 pcl-1.12 pcl-1.11 REQUIRED)
set(LL3D_PCL_LIBS)
foreach(lib pcl_registration pcl_filters pcl_search pcl_kdtree pcl_sample_consensus pcl_io pcl_common)
  find_library(${lib}_LIB ${lib} REQUIRED)
  list(APPEND LL3D_PCL_LIBS ${${lib}_LIB})
endforeach()

# ---- benchmarks (print figures; not tests) ----
if(NOT LL3D_SANITIZE)
  add_executable(ll3d_bench_core benchmarks/bench_core.cpp)
  target_link_libraries(ll3d_bench_core ll3d_aligner_core ll3d_aligner_sim)
  install(TARGETS ll3d_bench_core RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
endif()

install(TARGETS ll3d_aligner_core ll3d_aligner_sim
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION})
install(DIRECTORY include/ DESTINATION ${CATKIN_GLOBAL_INCLUDE_DESTINATION})


# ---- ROS layer: conversions + AlignerRos + the nodelet (one shared library), the node ----
# ROS headers are SYSTEM includes so that -Wall -Wextra reports our code only.
add_library(ll3d_aligner_nodelet SHARED
  src/ros/conversions.cpp
  src/ros/aligner_ros.cpp
  src/ros/aligner_ros_diagnostics.cpp
  src/ros/aligner_nodelet.cpp)
target_include_directories(ll3d_aligner_nodelet SYSTEM PUBLIC ${catkin_INCLUDE_DIRS})
target_link_libraries(ll3d_aligner_nodelet ll3d_aligner_core ${catkin_LIBRARIES})

add_executable(ll3d_aligner_node src/ros/aligner_node.cpp)
target_include_directories(ll3d_aligner_node SYSTEM PRIVATE ${catkin_INCLUDE_DIRS})
target_link_libraries(ll3d_aligner_node ${catkin_LIBRARIES})

install(TARGETS ll3d_aligner_nodelet
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_GLOBAL_LIB_DESTINATION})
install(TARGETS ll3d_aligner_node RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(FILES nodelets.xml DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
install(DIRECTORY launch config rviz DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})

# ---- tests ----
if(CATKIN_ENABLE_TESTING)
  # catkin links GTest::gtest only; the tests use gtest's main.
  function(ll3d_add_gtest name)
    catkin_add_gtest(${name} test/${name}.cpp)
    target_link_libraries(${name} ${ARGN} GTest::gtest_main)
  endfunction()
  # One gtest executable run as several ctest tests, so that `ctest -j` runs its slow parts side
  # by side: one test per gtest filter in FILTERS, or SHARDS round-robin shards of gtest's own
  # (GTEST_TOTAL_SHARDS). Each writes gtest-<name>-<k>.xml; COST (seconds, about) makes ctest start
  # the shards before the short tests (it runs the costliest first when it has no timing yet).
  function(ll3d_add_gtest_parts name)
    cmake_parse_arguments(ARG "" "SHARDS;COST" "SOURCES;LIBS;FILTERS" ${ARGN})
    catkin_add_executable_with_gtest(${name} ${ARG_SOURCES} EXCLUDE_FROM_ALL)
    target_link_libraries(${name} ${ARG_LIBS} GTest::gtest_main)
    add_dependencies(tests ${name})
    set(hows "")  # each part's environment
    foreach(filter IN LISTS ARG_FILTERS)
      list(APPEND hows "GTEST_FILTER='${filter}'")
    endforeach()
    if(ARG_SHARDS)
      math(EXPR last "${ARG_SHARDS} - 1")
      foreach(k RANGE ${last})
        list(APPEND hows "GTEST_TOTAL_SHARDS=${ARG_SHARDS} GTEST_SHARD_INDEX=${k}")
      endforeach()
    endif()
    set(k 0)
    foreach(how IN LISTS hows)
      set(xml gtest-${name}-${k}.xml)
      catkin_run_tests_target("gtest" ${name}-${k} ${xml} DEPENDENCIES ${name} COMMAND
        "${how} $<TARGET_FILE:${name}> --gtest_output=xml:${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/${xml}")
      if(ARG_COST)
        set_tests_properties(_ctest_${PROJECT_NAME}_gtest_${name}-${k} PROPERTIES COST ${ARG_COST})
      endif()
      math(EXPR k "${k} + 1")
    endforeach()
  endfunction()
  ll3d_add_gtest(test_closed_form ll3d_aligner_core)
  ll3d_add_gtest(test_voxel_grid ll3d_aligner_core ll3d_aligner_sim)
  ll3d_add_gtest(test_aligner ll3d_aligner_core ll3d_aligner_sim)
  # The slowest gtest under the sanitizers (~4 min): two shards.
  ll3d_add_gtest_parts(test_tracker SOURCES test/test_tracker.cpp
    LIBS ll3d_aligner_core ll3d_aligner_sim SHARDS 2 COST 200)
  # Map save/load; its PCD export is read back with PCL's own reader.
  ll3d_add_gtest(test_map_io ll3d_aligner_core ll3d_aligner_sim ${LL3D_PCL_LIBS})
  target_include_directories(test_map_io SYSTEM PRIVATE ${PCL_INCLUDE_DIR})
  ll3d_add_gtest(test_sim ll3d_aligner_sim)
  ll3d_add_gtest(test_deskew ll3d_aligner_core ll3d_aligner_sim)

  if(NOT LL3D_SANITIZE)
    ll3d_add_gtest(test_kitti ll3d_aligner_sim ${LL3D_PCL_LIBS})
    target_include_directories(test_kitti SYSTEM PRIVATE ${PCL_INCLUDE_DIR})
    # GCC reports -Warray-bounds inside PCL's inlined SVD estimation (not our code).
    target_compile_options(test_kitti PRIVATE -Wno-array-bounds)
  endif()
endif()

# ---- tools: sample drive -> bag, offline bag aligner, KITTI -> bag ----
foreach(tool simulate_drive align_bag kitti_to_bag record_tf)
  add_executable(ll3d_${tool} src/tools/${tool}.cpp)
  target_include_directories(ll3d_${tool} SYSTEM PRIVATE ${catkin_INCLUDE_DIRS})
  target_link_libraries(ll3d_${tool} ll3d_aligner_nodelet ll3d_aligner_sim ${catkin_LIBRARIES})
  install(TARGETS ll3d_${tool} RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
endforeach()
add_executable(ll3d_params src/tools/params.cpp)
target_link_libraries(ll3d_params ll3d_aligner_core)
install(TARGETS ll3d_params RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(PROGRAMS scripts/ll3d_accuracy_report scripts/ll3d_trajectory.py
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

if(CATKIN_ENABLE_TESTING)
  # The tools end to end (they run the built executables) and the offline tool on KITTI.
  set(LL3D_TOOL_DEFS
    LL3D_SIMULATE_DRIVE="$<TARGET_FILE:ll3d_simulate_drive>"
    LL3D_ALIGN_BAG="$<TARGET_FILE:ll3d_align_bag>"
    LL3D_KITTI_TO_BAG="$<TARGET_FILE:ll3d_kitti_to_bag>"
    LL3D_REPORT="${CMAKE_CURRENT_SOURCE_DIR}/scripts/ll3d_accuracy_report"
    LL3D_CONFIG="${CMAKE_CURRENT_SOURCE_DIR}/config/aligner.yaml")
  # The shared data's directory comes from io::sharedDataDir() (ll3d_aligner_sim; LL3D_DATA_DIR).
  ll3d_add_gtest(test_params_table ll3d_aligner_core)
  target_compile_definitions(test_params_table PRIVATE ${LL3D_TOOL_DEFS})
  ll3d_add_gtest(test_tools ll3d_aligner_sim)
  target_compile_definitions(test_tools PRIVATE ${LL3D_TOOL_DEFS})
  add_dependencies(test_tools ll3d_simulate_drive ll3d_align_bag ll3d_kitti_to_bag)
  if(NOT LL3D_SANITIZE)
    # Accuracy on the built-in drives (~9 min, most of it simulating the drives): the two long
    # hard drives in one part, the rest (each drive it simulates used by its tests only) in the
    # other.
    ll3d_add_gtest_parts(test_drives SOURCES test/test_drives.cpp
      FILTERS "Drives.HardSeed*" "-Drives.HardSeed*" COST 300)
    target_compile_definitions(test_drives PRIVATE ${LL3D_TOOL_DEFS})
    add_dependencies(test_drives ll3d_simulate_drive ll3d_align_bag)
    target_compile_definitions(test_kitti PRIVATE ${LL3D_TOOL_DEFS})
    add_dependencies(test_kitti ll3d_align_bag ll3d_kitti_to_bag)
  endif()
endif()

# ---- ROS layer tests ----
if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  find_package(roslaunch REQUIRED)

  # Conversions, no master: valid clouds (exact values) and every hostile layout. The hostile
  # test compiles the conversions itself under AddressSanitizer + UBSan, so that an
  # out-of-bounds read fails the test instead of passing by luck.
  catkin_add_gtest(test_conversions test/ros/test_conversions.cpp)
  target_link_libraries(test_conversions ll3d_aligner_nodelet GTest::gtest_main)
  ll3d_add_gtest(test_fuzz_regressions ll3d_aligner_nodelet)  # fuzz/ corpus + reproducers
  catkin_add_gtest(test_hostile_conversions
    test/ros/test_hostile_conversions.cpp src/ros/conversions.cpp)
  target_include_directories(test_hostile_conversions PRIVATE include)
  target_include_directories(test_hostile_conversions SYSTEM PRIVATE
    ${catkin_INCLUDE_DIRS} ${EIGEN3_INCLUDE_DIRS})
  target_link_libraries(test_hostile_conversions ll3d_aligner_core ${catkin_LIBRARIES}
    GTest::gtest_main)
  option(LL3D_SANITIZE_HOSTILE_TEST "build test_hostile_conversions with ASan/UBSan" ON)
  if(LL3D_SANITIZE_HOSTILE_TEST)
    target_compile_options(test_hostile_conversions PRIVATE
      -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
    target_link_options(test_hostile_conversions PRIVATE -fsanitize=address,undefined)
  endif()
  # Every driver's per-point time convention read right, malformed time fields refused (the
  # conversions compiled in under ASan/UBSan, as test_hostile_conversions).
  catkin_add_gtest(test_point_times test/ros/test_point_times.cpp src/ros/conversions.cpp)
  target_include_directories(test_point_times PRIVATE include)
  target_include_directories(test_point_times SYSTEM PRIVATE
    ${catkin_INCLUDE_DIRS} ${EIGEN3_INCLUDE_DIRS})
  target_link_libraries(test_point_times ll3d_aligner_core ${catkin_LIBRARIES} GTest::gtest_main)
  if(LL3D_SANITIZE_HOSTILE_TEST)
    target_compile_options(test_point_times PRIVATE
      -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
    target_link_options(test_point_times PRIVATE -fsanitize=address,undefined)
  endif()

  # The nodelet under rostest: tf values on a synthetic drive, hostile messages, parameters.
  add_rostest_gtest(test_nodelet test/ros/test_nodelet.test test/ros/test_nodelet.cpp)
  target_link_libraries(test_nodelet ll3d_aligner_nodelet ll3d_aligner_sim)
  add_dependencies(test_nodelet ll3d_aligner_nodelet ll3d_aligner_node)
  add_rostest_gtest(test_hostile test/ros/test_hostile.test test/ros/test_hostile.cpp)
  target_link_libraries(test_hostile ll3d_aligner_nodelet ll3d_aligner_sim)
  add_dependencies(test_hostile ll3d_aligner_nodelet ll3d_aligner_node)
  add_rostest_gtest(test_params test/ros/test_params.test test/ros/test_params.cpp)
  target_link_libraries(test_params ll3d_aligner_nodelet)
  add_dependencies(test_params ll3d_aligner_nodelet ll3d_aligner_node)
  # Map persistence through the nodelet: save, reload and continue, refusals, SIGKILL in a save.
  add_rostest_gtest(test_map_persistence test/ros/test_map_persistence.test
    test/ros/test_map_persistence.cpp)
  target_link_libraries(test_map_persistence ll3d_aligner_nodelet ll3d_aligner_sim)
  add_dependencies(test_map_persistence ll3d_aligner_nodelet)
  # The nodelet and ll3d_align_bag on the same sample drive: the same trajectory (issue 4).
  add_rostest_gtest(test_nodelet_vs_offline test/ros/test_nodelet_vs_offline.test
    test/ros/test_nodelet_vs_offline.cpp)
  target_link_libraries(test_nodelet_vs_offline ll3d_aligner_nodelet ll3d_aligner_sim)
  target_compile_definitions(test_nodelet_vs_offline PRIVATE ${LL3D_TOOL_DEFS})
  add_dependencies(test_nodelet_vs_offline ll3d_aligner_nodelet ll3d_aligner_node
    ll3d_simulate_drive ll3d_align_bag)
  # ... and on the raw drive, deskewed by both (the same executable with --raw).
  add_rostest(test/ros/test_nodelet_vs_offline_raw.test DEPENDENCIES test_nodelet_vs_offline)
  # Faults through the nodelet (issue 6): gravity missing/intermittent/stale, time jumps,
  # duplicate stamps, an unexpected cloud frame; tf values, published stamps and diagnostics.
  add_rostest_gtest(test_faults test/ros/test_faults.test test/ros/test_faults.cpp)
  target_link_libraries(test_faults ll3d_aligner_nodelet ll3d_aligner_sim)
  add_dependencies(test_faults ll3d_aligner_nodelet)
  # Publishing options: publish_tf false, a publish_child_frame whose tf is missing at first.
  add_rostest_gtest(test_publish_options test/ros/test_publish_options.test
    test/ros/test_publish_options.cpp)
  target_link_libraries(test_publish_options ll3d_aligner_nodelet ll3d_aligner_sim)
  add_dependencies(test_publish_options ll3d_aligner_nodelet)

  # replay.launch's `bag` has no default on purpose.
  roslaunch_add_file_check(launch IGNORE_UNSET_ARGS)
endif()

# ---- parts kept in their own directories: the peer benchmark, the fuzz targets ----
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/benchmarks/peers/CMakeLists.txt)
  add_subdirectory(benchmarks/peers)
endif()
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/CMakeLists.txt)
  add_subdirectory(fuzz)
endif()
