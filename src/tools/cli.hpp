// Command-line helpers shared by the tools (ll3d_align_bag, ll3d_simulate_drive,
// ll3d_kitti_to_bag): the argv loop, errors, outputs that appear only when complete.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <string>
#include <system_error>

#include <unistd.h>

namespace ll3d_aligner {
namespace tools {

/// Walks argv[1..]: `next()` is the current argument; `value()` the one after an option (a
/// missing value prints the usage and exits with 2).
class Args {
 public:
  Args(int argc, char** argv, void (*usage)()) : argc_(argc), argv_(argv), usage_(usage) {}
  bool more() const { return i_ < argc_; }
  std::string next() { return argv_[i_++]; }
  std::string value() {
    if (i_ >= argc_) {
      usage_();
      std::exit(2);
    }
    return argv_[i_++];
  }

 private:
  int argc_;
  char** argv_;
  void (*usage_)();
  int i_ = 1;
};

/// "TOOL: MESSAGE" on stderr; returns 1 (the exit code of a failed run).
inline int fail(const char* tool, const std::string& message) {
  std::fprintf(stderr, "%s: %s\n", tool, message.c_str());
  return 1;
}

/// `text` as a finite number, all of it (no trailing characters); false otherwise.
inline bool parseNumber(const std::string& text, double* out) {
  char* end = nullptr;
  *out = std::strtod(text.c_str(), &end);
  return end != text.c_str() && *end == '\0' && std::isfinite(*out);
}

/// The stamps a bag can hold: ros::Time is 32-bit seconds, and rosbag refuses time 0 [s].
constexpr double kMinBagStamp = 1.0, kMaxBagStamp = 4e9;

/// A stamp as a trajectory file's first column, exact to the nanosecond ("1700000000.050000000";
/// at a stream's default precision every epoch stamp is "1.7e+09"). An nsec of a second or more
/// (a message's stamp is not normalized) carries into sec.
inline std::string stampText(std::uint32_t sec, std::uint32_t nsec) {
  const std::uint64_t s = std::uint64_t{sec} + nsec / 1000000000u;
  char text[32];
  std::snprintf(text, sizeof text, "%llu.%09u", static_cast<unsigned long long>(s),
                static_cast<unsigned>(nsec % 1000000000u));
  return text;
}

/// A stamp in seconds (finite, ≥ 0) as text with nine decimals.
inline std::string stampText(double seconds) {
  char text[48];
  std::snprintf(text, sizeof text, "%.9f", seconds);
  return text;
}

/// What a failed bag read means to a user: a bag cut short (a recorder killed) has no index.
inline std::string bagReadError(const std::string& path, const std::exception& e) {
  return "reading '" + path + "' failed: " + e.what() +
         " (a truncated bag, e.g. from a recorder that was killed, may be repaired with "
         "`rosbag reindex " +
         path + "`)";
}

/// An output file written under a temporary name next to it (PATH.partial-PID) and renamed onto
/// PATH by commit(): a run that fails or is killed leaves no partial PATH (and an older PATH as
/// it was). Abandoned without commit(), the temporary is removed.
class AtomicOutput {
 public:
  explicit AtomicOutput(std::string path)
      : path_(std::move(path)), temp_(path_ + ".partial-" + std::to_string(::getpid())) {}
  AtomicOutput(const AtomicOutput&) = delete;
  AtomicOutput& operator=(const AtomicOutput&) = delete;
  ~AtomicOutput() {
    if (!committed_) {
      std::error_code ec;
      std::filesystem::remove(temp_, ec);
    }
  }
  /// Where to write.
  const std::string& temp() const { return temp_; }
  const std::string& path() const { return path_; }
  /// Renames the temporary onto the path; "" or the error.
  std::string commit() {
    std::error_code ec;
    std::filesystem::rename(temp_, path_, ec);
    if (ec) return "cannot rename '" + temp_ + "' to '" + path_ + "': " + ec.message();
    committed_ = true;
    return "";
  }

 private:
  std::string path_, temp_;
  bool committed_ = false;
};

}  // namespace tools
}  // namespace ll3d_aligner
