// readPointCloud2 on malformed and hostile messages: every rejection names the problem, nothing
// is read out of bounds (this test is also built with AddressSanitizer when available), and a
// random-layout fuzz never crashes. No master.
#include <gtest/gtest.h>

#include <cstdint>
#include <limits>
#include <random>

#include "cloud_builder.hpp"
#include "ll3d_aligner/ros/conversions.hpp"

using namespace ll3d_aligner;
using ll3d_aligner::test::makeCloud;
using sensor_msgs::PointField;

namespace {

sensor_msgs::PointCloud2 goodCloud(std::uint32_t width = 8, std::uint32_t height = 2) {
  PointVector p;
  for (std::uint32_t i = 0; i < width * height; ++i) p.emplace_back(1.0f * i, 2.0f, 3.0f);
  return makeCloud(p, width, height);
}

// Expects a rejection whose message contains `what`, with an empty output.
void expectRejected(const sensor_msgs::PointCloud2& msg, const std::string& what) {
  PointVector out(3, Eigen::Vector3f::Zero());
  std::size_t skipped = 7;
  const std::string err = readPointCloud2(msg, &out, &skipped);
  EXPECT_NE(err, "") << "accepted; expected an error about " << what;
  EXPECT_NE(err.find(what), std::string::npos) << "error '" << err << "' does not mention " << what;
  EXPECT_TRUE(out.empty());
}

}  // namespace

TEST(HostileCloud, MissingField) {
  for (const char* name : {"x", "y", "z"}) {
    sensor_msgs::PointCloud2 msg = goodCloud();
    for (auto& f : msg.fields) {
      if (f.name == name) f.name = "w";
    }
    expectRejected(msg, std::string("missing field '") + name + "'");
  }
}

TEST(HostileCloud, WrongDatatype) {
  const std::uint8_t kBad[] = {PointField::INT8,
                               PointField::UINT8,
                               PointField::INT16,
                               PointField::UINT16,
                               PointField::INT32,
                               PointField::UINT32,
                               0,
                               9,
                               255};
  for (std::uint8_t dt : kBad) {
    sensor_msgs::PointCloud2 msg = goodCloud();
    msg.fields[1].datatype = dt;  // y
    expectRejected(msg, "field 'y' has datatype");
  }
}

TEST(HostileCloud, FieldCountNotOne) {
  for (std::uint32_t count : {0u, 2u, 0xFFFFFFFFu}) {
    sensor_msgs::PointCloud2 msg = goodCloud();
    msg.fields[2].count = count;  // z
    expectRejected(msg, "count");
  }
}

TEST(HostileCloud, FieldBeyondPointStep) {
  sensor_msgs::PointCloud2 msg = goodCloud();
  msg.fields[0].offset = 29;  // 29 + 4 > 32
  expectRejected(msg, "beyond point_step");
  msg.fields[0].offset = 0xFFFFFFFFu;  // offset + size overflows 32 bits
  expectRejected(msg, "beyond point_step");
  msg = goodCloud();
  msg.point_step = 8;  // z at 8 no longer fits
  msg.row_step = msg.width * 8;
  expectRejected(msg, "beyond point_step");
}

TEST(HostileCloud, ZeroPointStep) {
  sensor_msgs::PointCloud2 msg = goodCloud();
  msg.point_step = 0;
  expectRejected(msg, "point_step is 0");
}

TEST(HostileCloud, RowStepTooSmall) {
  sensor_msgs::PointCloud2 msg = goodCloud();
  msg.row_step = msg.width * msg.point_step - 1;
  expectRejected(msg, "row_step");
  msg.row_step = 0;
  expectRejected(msg, "row_step");
}

TEST(HostileCloud, DataTooShort) {
  sensor_msgs::PointCloud2 msg = goodCloud();
  msg.data.resize(msg.data.size() - 1);
  expectRejected(msg, "data holds");
  msg.data.clear();
  expectRejected(msg, "data holds");
}

TEST(HostileCloud, HugeWidthWithLittleData) {
  sensor_msgs::PointCloud2 msg = goodCloud();
  msg.width = 100000000;
  msg.height = 1;
  msg.row_step = msg.width * msg.point_step;  // consistent layout, 3.2 GB promised, 512 B given
  expectRejected(msg, "data holds");
  // row_step wraps in 32 bits: width*point_step does not fit, so row_step cannot be >= it.
  msg.width = 0xFFFFFFFFu;
  msg.row_step = 0xFFFFFFFFu;
  expectRejected(msg, "row_step");
}

TEST(HostileCloud, WidthTimesHeightHuge) {
  sensor_msgs::PointCloud2 msg = goodCloud();
  msg.width = 0xFFFFFFFFu;
  msg.height = 0xFFFFFFFFu;
  msg.point_step = 1;
  msg.fields = {pointField("x", 0, PointField::FLOAT32)};  // would be beyond point_step anyway
  PointVector out;
  EXPECT_NE(readPointCloud2(msg, &out, nullptr), "");
  EXPECT_TRUE(out.empty());
  // width*height ~ 2^64 points would not even fit in memory as a PointVector.
  msg = goodCloud();
  msg.width = 0xFFFFFFFFu;
  msg.height = 0xFFFFFFFFu;
  msg.point_step = 12;
  msg.row_step = 0xFFFFFFFFu;  // < width*point_step
  expectRejected(msg, "width*height overflows");
}

TEST(HostileCloud, BigEndian) {
  sensor_msgs::PointCloud2 msg = goodCloud();
  msg.is_bigendian = true;
  expectRejected(msg, "big-endian");
}

TEST(HostileCloud, EmptyCloudIsValid) {
  sensor_msgs::PointCloud2 msg;  // no fields, no data
  PointVector out(4);
  std::size_t skipped = 9;
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_TRUE(out.empty());
  EXPECT_EQ(skipped, 0u);
  msg = goodCloud();
  msg.width = 0;
  msg.row_step = 0;
  msg.data.clear();
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_TRUE(out.empty());
  msg = goodCloud();
  msg.height = 0;
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_TRUE(out.empty());
}

TEST(HostileCloud, AllNaN) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const PointVector p(100, Eigen::Vector3f(nan, nan, nan));
  const sensor_msgs::PointCloud2 msg = makeCloud(p, 10, 10);
  PointVector out;
  std::size_t skipped = 0;
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_TRUE(out.empty());
  EXPECT_EQ(skipped, 100u);
}

TEST(HostileCloud, DuplicateCoordinateFieldIsRejected) {
  for (int i = 0; i < 3; ++i) {
    sensor_msgs::PointCloud2 msg = goodCloud();
    sensor_msgs::PointField again = msg.fields[i];
    msg.fields.push_back(again);
    expectRejected(msg, "field '" + std::string(1, "xyz"[i]) + "' appears 2 times");
  }
}

TEST(HostileCloud, OverlappingFieldsAreRead) {
  // x, y and z at the same offset: odd but within bounds, so it is read as-is.
  sensor_msgs::PointCloud2 msg = goodCloud(4, 1);
  msg.fields[1].offset = 0;
  msg.fields[2].offset = 0;
  PointVector out;
  EXPECT_EQ(readPointCloud2(msg, &out, nullptr), "");
  ASSERT_EQ(out.size(), 4u);
  EXPECT_EQ(out[3], Eigen::Vector3f(3.0f, 3.0f, 3.0f));
}

TEST(HostileCloud, LastPointEndsExactlyAtTheData) {
  // The tightest legal layout: last row has no padding beyond the last point's z.
  sensor_msgs::PointCloud2 msg = goodCloud(3, 1);
  msg.fields.resize(3);
  msg.point_step = 12;
  msg.row_step = 36;
  msg.data.resize(36);
  for (int i = 0; i < 9; ++i) ll3d_aligner::test::put<float>(&msg, 4 * i, 1.0f * i);
  PointVector out;
  EXPECT_EQ(readPointCloud2(msg, &out, nullptr), "");
  ASSERT_EQ(out.size(), 3u);
  EXPECT_EQ(out[2], Eigen::Vector3f(6.0f, 7.0f, 8.0f));
}

TEST(HostileCloud, RandomLayoutsNeverCrash) {
  std::mt19937 rng(42);
  auto pick = [&](std::uint32_t n) {
    return std::uniform_int_distribution<std::uint32_t>(0, n)(rng);
  };
  int accepted = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    sensor_msgs::PointCloud2 msg;
    msg.width = pick(4) == 0 ? 0xFFFFFFFFu - pick(3) : pick(20);
    msg.height = pick(4) == 0 ? 0xFFFFFFFFu - pick(3) : pick(5);
    msg.point_step = pick(4) == 0 ? 0xFFFFFFFFu - pick(3) : pick(40);
    msg.row_step = pick(3) == 0 ? pick(0xFFFFFFFFu) : msg.width * msg.point_step + pick(8) - 4;
    msg.is_bigendian = pick(10) == 0;
    for (const char* name : {"x", "y", "z", "i"}) {
      if (pick(12) == 0) continue;
      const std::uint8_t dt =
          pick(3) == 0
              ? static_cast<std::uint8_t>(pick(9))
              : static_cast<std::uint8_t>(pick(1) ? PointField::FLOAT32 : PointField::FLOAT64);
      msg.fields.push_back(pointField(name, pick(5) == 0 ? pick(0xFFFFFFFFu) : pick(40), dt,
                                      pick(8) == 0 ? pick(3) : 1));
    }
    msg.data.resize(pick(2000));
    for (auto& b : msg.data) b = static_cast<std::uint8_t>(pick(255));
    PointVector out;
    std::size_t skipped = 0;
    const std::string err = readPointCloud2(msg, &out, &skipped);
    if (err.empty()) {
      ++accepted;
      const std::uint64_t n = static_cast<std::uint64_t>(msg.width) * msg.height;
      EXPECT_EQ(out.size() + skipped, n);
      if (n > 0) {
        EXPECT_LE(static_cast<std::uint64_t>(msg.row_step) * msg.height, msg.data.size());
      }
    } else {
      EXPECT_TRUE(out.empty());
    }
  }
  EXPECT_GT(accepted, 100);  // the fuzz does reach the reading loop
}
