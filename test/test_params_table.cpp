// The parameter table (core/params.hpp): config/aligner.yaml is its output; every default is
// valid; every range, type and choice is enforced by setParam/validate naming the parameter; a
// misspelt name names the closest real one; the offline tools' file reader gives the defaults.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>

#include "ll3d_aligner/core/params.hpp"

using namespace ll3d_aligner;

namespace {

std::string readFile(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

// validate() of the defaults with `name` set to `v`: the error, which must name `name`.
template <typename T>
std::string refusal(const std::string& name, const T& v) {
  Params p;
  const std::string set = setParam(&p, name, ParamValue(v));
  return set.empty() ? validate(p) : set;
}

}  // namespace

TEST(ParamTable, ConfigFileIsTheTablesOutput) {
  EXPECT_EQ(readFile(LL3D_CONFIG), annotatedYaml())
      << "config/aligner.yaml is out of date: regenerate it with `ll3d_params > "
         "config/aligner.yaml`";
}

TEST(ParamTable, NamesAreUniqueAndDefaultsValid) {
  std::set<std::string> names;
  for (const ParamSpec& s : paramTable()) {
    EXPECT_TRUE(names.insert(s.name).second) << s.name;
    EXPECT_NE(std::string(s.doc), "") << s.name;
  }
  EXPECT_EQ(validate(Params()), "");
  EXPECT_GE(names.size(), 60u);
}

TEST(ParamTable, TheFileReaderGivesTheDefaults) {
  Params p;
  ASSERT_EQ(loadParamsFile(LL3D_CONFIG, &p), "");
  const Params defaults;
  for (const ParamSpec& s : paramTable())
    EXPECT_EQ(paramText(p, s), paramText(defaults, s)) << s.name;
}

TEST(ParamTable, EveryRangeIsEnforcedNamingTheParameter) {
  for (const ParamSpec& s : paramTable()) {
    SCOPED_TRACE(s.name);
    if (s.type == ParamSpec::Type::kDouble) {
      if (std::isfinite(s.min)) {
        EXPECT_NE(refusal(s.name, s.min - 1e-6 * (1.0 + std::fabs(s.min))).find(s.name),
                  std::string::npos);
      }
      if (std::isfinite(s.max)) {
        EXPECT_NE(refusal(s.name, s.max + 1e-6 * (1.0 + std::fabs(s.max))).find(s.name),
                  std::string::npos);
      }
      if (s.min_open) {
        EXPECT_NE(refusal(s.name, s.min).find(s.name), std::string::npos);
      }
      EXPECT_NE(refusal(s.name, std::numeric_limits<double>::quiet_NaN()).find(s.name),
                std::string::npos);
      EXPECT_NE(refusal(s.name, std::numeric_limits<double>::infinity()).find(s.name),
                std::string::npos);
      EXPECT_NE(refusal(s.name, std::string("x")).find("a number"), std::string::npos);
    } else if (s.type == ParamSpec::Type::kInt) {
      if (std::isfinite(s.min)) {
        EXPECT_NE(refusal(s.name, static_cast<long long>(s.min) - 1).find(s.name),
                  std::string::npos);
      }
      if (std::isfinite(s.max)) {
        EXPECT_NE(refusal(s.name, static_cast<long long>(s.max) + 1).find(s.name),
                  std::string::npos);
      }
      EXPECT_NE(refusal(s.name, 2.5).find("an integer"), std::string::npos);
    } else if (s.type == ParamSpec::Type::kBool) {
      EXPECT_NE(refusal(s.name, 1LL).find("a boolean"), std::string::npos);
    } else {
      EXPECT_NE(refusal(s.name, 3LL).find("a string"), std::string::npos);
      if (s.choices[0] != '\0') {
        EXPECT_NE(refusal(s.name, std::string("no-such-choice")).find(s.name), std::string::npos);
      }
    }
  }
}

TEST(ParamTable, TextValuesAreReadAsYamlScalars) {
  Params p;
  EXPECT_EQ(setParamText(&p, "voxel_size", "1"), "");  // an integer for a double
  EXPECT_EQ(p.grid.voxel_size, 1.0);
  EXPECT_EQ(setParamText(&p, "translation_tolerance", "1.0e-4"), "");
  EXPECT_EQ(p.aligner.translation_tolerance, 1e-4);
  EXPECT_EQ(setParamText(&p, "accelerate", "false"), "");
  EXPECT_FALSE(p.aligner.accelerate);
  EXPECT_EQ(setParamText(&p, "odom_frame", "\"\""), "");
  EXPECT_EQ(p.node.odom_frame, "");
  EXPECT_EQ(setParamText(&p, "odom_frame", "local_utm"), "");
  EXPECT_EQ(p.node.odom_frame, "local_utm");
  // YAML 1.1 reads an unquoted off/on as a boolean: a choice of on/off takes it.
  EXPECT_EQ(setParam(&p, "deskew", ParamValue(false)), "");
  EXPECT_EQ(p.node.deskew, "off");
  EXPECT_EQ(setParam(&p, "deskew", ParamValue(true)), "");
  EXPECT_EQ(p.node.deskew, "on");
  EXPECT_NE(setParam(&p, "grid_frame", ParamValue(true)).find("a string"), std::string::npos);
  EXPECT_NE(setParamText(&p, "max_iterations", "2.5").find("an integer"), std::string::npos);
  EXPECT_NE(setParamText(&p, "max_iterations", "99999999999999999999").find("out of range"),
            std::string::npos);
  // Too large for a double: strtod gives inf, which no parameter takes (found by fuzz_params).
  const double voxel = p.grid.voxel_size;
  EXPECT_NE(setParamText(&p, "voxel_size", "9e999").find("a finite number"), std::string::npos);
  EXPECT_EQ(p.grid.voxel_size, voxel);
}

TEST(ParamTable, AMisspeltNameNamesTheClosest) {
  Params p;
  const std::string e = setParamText(&p, "voxle_size", "0.3");
  EXPECT_NE(e.find("unknown parameter 'voxle_size'"), std::string::npos) << e;
  EXPECT_NE(e.find("did you mean 'voxel_size'"), std::string::npos) << e;
  EXPECT_EQ(closestParamName("inovation_gate"), "innovation_gate");
}

TEST(ParamTable, TheParametersMustAgreeWithEachOther) {
  Params p;
  p.grid.voxel_size = 2.0;
  p.grid.half_extent_xy = 1.0;
  EXPECT_NE(validate(p).find("half_extent_xy"), std::string::npos);
  p = Params();
  p.grid.z_min = 1.0;
  p.grid.z_max = 1.2;
  EXPECT_NE(validate(p).find("z_max - z_min"), std::string::npos);
  p = Params();
  p.grid.max_points_per_voxel = 4;
  EXPECT_NE(validate(p).find("max_points_per_voxel"), std::string::npos);
  p = Params();
  p.node.save_map_on_shutdown = true;
  EXPECT_NE(validate(p).find("save_map_on_shutdown"), std::string::npos);
  p = Params();
  p.node.odom_frame = "grid";
  EXPECT_NE(validate(p).find("odom_frame"), std::string::npos);
}
