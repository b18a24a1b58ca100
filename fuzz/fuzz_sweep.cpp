// libFuzzer target: the nodelet's whole per-sweep path (conversion, frame checks, gravity and
// motion hint, Tracker, outputs) over a sequence of fuzzed sweeps. The entry is in
// fuzz_targets.hpp.
#include "fuzz_targets.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  return ll3d_aligner::fuzz::fuzzSweep(data, size);
}
