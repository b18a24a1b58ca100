// ll3d_params: prints the annotated parameters file (config/aligner.yaml) from the parameter
// table of core/params.hpp: every parameter with its default, meaning, unit and allowed range.
// The committed config/aligner.yaml is this output (test_params checks it).
#include <cstdio>
#include <cstring>

#include "ll3d_aligner/core/params.hpp"

int main(int argc, char** argv) {
  if (argc > 1 && (std::strcmp(argv[1], "-h") == 0 || std::strcmp(argv[1], "--help") == 0)) {
    std::printf("usage: ll3d_params > aligner.yaml   (the annotated parameters file)\n");
    return 0;
  }
  std::fputs(ll3d_aligner::annotatedYaml().c_str(), stdout);
  return 0;
}
