# libFuzzer targets (clang only: the normal GCC build adds nothing here). ./run test configures
# the package with clang into a build directory of its own and builds just these targets:
#   fuzz_conversions  arbitrary PointCloud2 messages into the reader (src/ros/conversions.cpp)
#   fuzz_sweep        the nodelet's per-sweep path: conversion, Tracker, outputs
#   ll3d_make_seeds   writes the seed corpus (fuzz/corpus/, kept in git)
# The entry functions live in fuzz_targets.hpp; test/test_fuzz_regressions.cpp runs them over the
# corpus and the crash reproducers (fuzz/regressions/) in the normal build.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES Clang)
  return()
endif()

# Everything the targets execute is instrumented: the core and the conversions are compiled here
# again with coverage feedback, ASan and UBSan, with assertions (Eigen's too) on. The core gets
# edge coverage only: comparison tracing inside Eigen's loops cost ~10x the speed of fuzz_sweep.
set(LL3D_FUZZ_SAN -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
set(LL3D_FUZZ_OPT -O2 -g -UNDEBUG)
add_library(ll3d_fuzz_core STATIC
  ${PROJECT_SOURCE_DIR}/src/core/closed_form.cpp
  ${PROJECT_SOURCE_DIR}/src/core/voxel_grid.cpp
  ${PROJECT_SOURCE_DIR}/src/core/aligner.cpp
  ${PROJECT_SOURCE_DIR}/src/core/tracker.cpp)
target_include_directories(ll3d_fuzz_core PUBLIC ${PROJECT_SOURCE_DIR}/include)
target_include_directories(ll3d_fuzz_core SYSTEM PUBLIC ${EIGEN3_INCLUDE_DIRS})
target_compile_options(ll3d_fuzz_core PUBLIC ${LL3D_FUZZ_SAN} ${LL3D_FUZZ_OPT}
  PRIVATE -fsanitize-coverage=inline-8bit-counters,pc-table)
target_link_options(ll3d_fuzz_core PUBLIC -fsanitize=address,undefined)
target_link_libraries(ll3d_fuzz_core PUBLIC Threads::Threads)

add_library(ll3d_fuzz_code STATIC ${PROJECT_SOURCE_DIR}/src/ros/conversions.cpp)
target_include_directories(ll3d_fuzz_code SYSTEM PUBLIC ${catkin_INCLUDE_DIRS})
target_compile_options(ll3d_fuzz_code PRIVATE -fsanitize=fuzzer-no-link)
target_link_libraries(ll3d_fuzz_code PUBLIC ll3d_fuzz_core ${catkin_LIBRARIES})

foreach(target fuzz_conversions fuzz_sweep)
  add_executable(${target} ${target}.cpp)
  target_compile_options(${target} PRIVATE -fsanitize=fuzzer)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer)
  target_link_libraries(${target} ll3d_fuzz_code)
endforeach()

add_executable(ll3d_make_seeds make_seeds.cpp)
target_link_libraries(ll3d_make_seeds ll3d_fuzz_code)
