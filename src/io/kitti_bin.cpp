#include "ll3d_aligner/io/kitti_bin.hpp"

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <vector>

namespace ll3d_aligner {
namespace io {

std::string readKittiBin(const std::string& path, PointVector* points,
                         std::vector<float>* intensity) {
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) return "cannot open '" + path + "'";
  const std::streamsize bytes = f.tellg();
  if (bytes < 0 || bytes % 16 != 0) {
    return "'" + path + "' is " + std::to_string(bytes) +
           " bytes, not a multiple of 16 (float32 x y z intensity)";
  }
  std::vector<float> buf(static_cast<std::size_t>(bytes / 4));
  f.seekg(0);
  if (!f.read(reinterpret_cast<char*>(buf.data()), bytes)) return "cannot read '" + path + "'";
  points->clear();
  points->reserve(buf.size() / 4);
  if (intensity != nullptr) {
    intensity->clear();
    intensity->reserve(buf.size() / 4);
  }
  for (std::size_t i = 0; i + 3 < buf.size(); i += 4) {
    points->emplace_back(buf[i], buf[i + 1], buf[i + 2]);
    if (intensity != nullptr) intensity->push_back(buf[i + 3]);
  }
  return "";
}

std::string sharedDataDir() {
  const char* env = std::getenv("LL3D_DATA_DIR");
  if (env != nullptr && *env != '\0') return env;
#ifdef LL3D_SHARED_DATA_DIR
  return LL3D_SHARED_DATA_DIR;
#else
  return "../shared/data";
#endif
}

std::string missingSharedData(const std::string& subdir) {
  const std::string path = sharedDataDir() + "/" + subdir;
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) return "";
  const char* env = std::getenv("LL3D_DATA_DIR");
  const bool from_env = env != nullptr && *env != '\0';
  return "no shared data: '" + path + "' is not a directory (" +
         (from_env ? std::string("LL3D_DATA_DIR=") + env
                   : std::string("the build-time default; LL3D_DATA_DIR is not set")) +
         "); set LL3D_DATA_DIR to the directory holding " + subdir + "/";
}

}  // namespace io
}  // namespace ll3d_aligner
