// libFuzzer target: parameters files (loadParamsText). The entry is in fuzz_targets.hpp.
#include "fuzz_targets.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  return ll3d_aligner::fuzz::fuzzParams(data, size);
}
