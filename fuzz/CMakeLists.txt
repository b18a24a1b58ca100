# libFuzzer targets (clang only: the normal GCC build adds nothing here). ./run test configures
# the package with clang into a build directory of its own and builds just these targets:
#   fuzz_conversions  arbitrary PointCloud2 messages into the reader (src/ros/conversions.cpp)
#   fuzz_sweep        the nodelet's per-sweep path: conversion, Session (Tracker, deskew), outputs
#   fuzz_params       parameters files (the table's text reader)
#   fuzz_map          map files (the decoder), then a tracker resumed on what was loaded
#   ll3d_make_seeds   writes the seed corpus (fuzz/corpus/, kept in git)
# The entry functions live in fuzz_targets.hpp; test/test_fuzz_regressions.cpp runs them over the
# corpus and the crash reproducers (fuzz/regressions/) in the normal build.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES Clang)
  return()
endif()

# Everything the targets execute is instrumented: the core and the conversions are compiled here
# again with ASan, UBSan and coverage feedback. The library gets edge coverage only: comparison
# tracing inside Eigen's loops took most of fuzz_sweep's time (and the linker keeps one copy of
# each Eigen template instance for all objects). The reader's own target compiles conversions.cpp
# again with the full fuzzer instrumentation. NDEBUG stays (Release): with Eigen's assertions on,
# nothing of Eigen was inlined any more under the sanitizers.
set(LL3D_FUZZ_SAN -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
set(LL3D_FUZZ_OPT -O2 -g)
add_library(ll3d_fuzz_code STATIC ${LL3D_CORE_SOURCES}
  ${PROJECT_SOURCE_DIR}/src/ros/conversions.cpp)
target_include_directories(ll3d_fuzz_code PUBLIC ${PROJECT_SOURCE_DIR}/include)
target_include_directories(ll3d_fuzz_code SYSTEM PUBLIC ${catkin_INCLUDE_DIRS} ${EIGEN3_INCLUDE_DIRS})
target_compile_options(ll3d_fuzz_code PUBLIC ${LL3D_FUZZ_SAN} ${LL3D_FUZZ_OPT}
  PRIVATE -fsanitize-coverage=inline-8bit-counters,pc-table)
target_link_options(ll3d_fuzz_code PUBLIC -fsanitize=address,undefined)
target_link_libraries(ll3d_fuzz_code PUBLIC ${catkin_LIBRARIES} Threads::Threads)

add_executable(fuzz_conversions fuzz_conversions.cpp ${PROJECT_SOURCE_DIR}/src/ros/conversions.cpp)
target_compile_options(fuzz_conversions PRIVATE -fsanitize=fuzzer)
foreach(target fuzz_sweep fuzz_params fuzz_map)
  add_executable(${target} ${target}.cpp)
  target_compile_options(${target} PRIVATE -fsanitize-coverage=inline-8bit-counters,pc-table)
endforeach()
foreach(target fuzz_conversions fuzz_sweep fuzz_params fuzz_map)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer)
  target_link_libraries(${target} ll3d_fuzz_code)
endforeach()

add_executable(ll3d_make_seeds make_seeds.cpp)
target_link_libraries(ll3d_make_seeds ll3d_fuzz_code)
