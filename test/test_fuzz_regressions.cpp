// The fuzz targets' entry functions (fuzz/fuzz_targets.hpp) over every input kept in git: the
// seed corpus (fuzz/corpus/<target>/) and each crash reproducer the fuzzer found
// (fuzz/regressions/<target>/). Built with GCC in the normal build (and under ASan + UBSan in the
// LL3D_SANITIZE build), so a fixed crash stays fixed without clang. A crash aborts this test.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "../fuzz/fuzz_targets.hpp"

namespace fs = std::filesystem;

namespace {

const fs::path kFuzzDir = fs::path(__FILE__).parent_path().parent_path() / "fuzz";

std::vector<fs::path> inputs(const std::string& sub, const std::string& target) {
  std::vector<fs::path> out;
  const fs::path dir = kFuzzDir / sub / target;
  if (!fs::is_directory(dir)) return out;
  for (const fs::directory_entry& e : fs::directory_iterator(dir)) {
    if (e.is_regular_file() && e.path().filename().string()[0] != '.') out.push_back(e.path());
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<std::uint8_t> readFile(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(f),
                                   std::istreambuf_iterator<char>());
}

// Runs `entry` over every file of the corpus and of the regressions of `target`; returns the count.
std::size_t runAll(const std::string& target, int (*entry)(const std::uint8_t*, std::size_t)) {
  std::size_t n = 0;
  for (const char* sub : {"corpus", "regressions"}) {
    for (const fs::path& p : inputs(sub, target)) {
      // Printed before running: a crash aborts the test, and the last line names its input.
      std::fprintf(stderr, "[fuzz input] %s\n", p.c_str());
      std::fflush(stderr);
      const std::vector<std::uint8_t> bytes = readFile(p);
      EXPECT_EQ(entry(bytes.data(), bytes.size()), 0) << p;
      ++n;
    }
  }
  return n;
}

}  // namespace

TEST(FuzzRegressions, Conversions) {
  ASSERT_FALSE(inputs("corpus", "fuzz_conversions").empty()) << kFuzzDir;
  EXPECT_GT(runAll("fuzz_conversions", ll3d_aligner::fuzz::fuzzConversions), 0u);
}

TEST(FuzzRegressions, Sweep) {
  ASSERT_FALSE(inputs("corpus", "fuzz_sweep").empty()) << kFuzzDir;
  EXPECT_GT(runAll("fuzz_sweep", ll3d_aligner::fuzz::fuzzSweep), 0u);
}

TEST(FuzzRegressions, EmptyAndTinyInputs) {
  // Every input is valid in the encoding, down to no byte at all.
  const std::uint8_t bytes[16] = {};
  for (std::size_t n = 0; n <= sizeof(bytes); ++n) {
    EXPECT_EQ(ll3d_aligner::fuzz::fuzzConversions(bytes, n), 0);
    EXPECT_EQ(ll3d_aligner::fuzz::fuzzSweep(bytes, n), 0);
  }
}
