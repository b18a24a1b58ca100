// Running the package's command-line tools from a gtest: one temporary directory per test binary
// (removed when the tests end: the bags written there are hundreds of MB), a command's exit code
// and output, a number of a JSON report.
#pragma once

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <limits>
#include <string>

namespace ll3d_aligner {
namespace test {

inline const std::string kToolTmp = [] {
  char tmpl[] = "/tmp/ll3d_tools_XXXXXX";
  const char* dir = mkdtemp(tmpl);
  return std::string(dir != nullptr ? dir : "/tmp");
}();

class RemoveToolTmp : public ::testing::Environment {
 public:
  void TearDown() override {
    if (kToolTmp != "/tmp" && std::system(("rm -rf " + kToolTmp).c_str()) != 0)
      std::fprintf(stderr, "cannot remove %s\n", kToolTmp.c_str());
  }
};
inline const auto* const kRemoveToolTmp = ::testing::AddGlobalTestEnvironment(new RemoveToolTmp);

/// Runs `cmd` through the shell, its stdout and stderr into `output`; its exit code (−1 when it
/// did not exit, e.g. killed by a signal).
inline int runTool(const std::string& cmd, std::string* output = nullptr) {
  const std::string full = cmd + " > " + kToolTmp + "/out.txt 2>&1";
  const int rc = std::system(full.c_str());
  if (output != nullptr) {
    std::ifstream f(kToolTmp + "/out.txt");
    output->assign(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
  }
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

/// The number at `path` (e.g. "['relative']['trans_err_pct']") of a JSON file; a missing key
/// fails the test and gives NaN (a value of 0 would pass an upper bound silently).
inline double jsonValue(const std::string& file, const std::string& path) {
  std::string out;
  const int rc = runTool("/usr/bin/python3 -c \"import json; d=json.load(open('" + file +
                             "')); print(float(d" + path + "))\"",
                         &out);
  EXPECT_EQ(rc, 0) << path << ": " << out;
  return rc == 0 ? std::atof(out.c_str()) : std::numeric_limits<double>::quiet_NaN();
}

}  // namespace test
}  // namespace ll3d_aligner
