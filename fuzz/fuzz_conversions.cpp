// libFuzzer target: arbitrary PointCloud2 messages (fields, layout, sizes, data) into
// readPointCloud2 and back through writePointCloud2. The entry is in fuzz_targets.hpp.
#include "fuzz_targets.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  return ll3d_aligner::fuzz::fuzzConversions(data, size);
}
