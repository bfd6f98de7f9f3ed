// Tests of the PLY and xyz readers (client/point_cloud_io.h): values parsed
// from hand-written files, skipped properties and elements, and the line /
// element / property named by every error.
#include "client/point_cloud_io.h"

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace blindspot {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

// ----------------------------------------------------------------- helpers

// Little-endian bytes of a value, appended to `out`.
template <typename T>
void Put(std::string* out, T value) {
  unsigned char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  // The test machine is little-endian (x86-64, aarch64); make sure.
  const uint16_t probe = 1;
  unsigned char first;
  std::memcpy(&first, &probe, 1);
  ASSERT_EQ(first, 1) << "big-endian host";
  out->append(reinterpret_cast<const char*>(bytes), sizeof(T));
}

std::string WriteTemp(const std::string& name, const std::string& contents) {
  const std::string path = ::testing::TempDir() + "/" + name;
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << contents;
  return path;
}

// --------------------------------------------------------------- PLY ascii

TEST(PlyAsciiTest, ReadsXyzAndSkipsOtherPropertiesAndElements) {
  const std::string ply =
      "ply\n"
      "format ascii 1.0\n"
      "comment made by hand\n"
      "obj_info nothing\n"
      "element camera 1\n"
      "property float view_x\n"
      "property list uchar int ids\n"
      "element vertex 3\n"
      "property uchar red\n"
      "property float x\n"
      "property float nx\n"
      "property float y\n"
      "property list uchar float extra\n"
      "property float z\n"
      "element face 2\n"
      "property list uchar int vertex_indices\n"
      "end_header\n"
      "0.5 3 7 8 9\n"
      "255 1.5 0 -2.25 2 9.5 8.5 3\n"
      "0 -1 0 0 0 0.125\n"
      "12 100.75 1 4096 1 7 -8\n"
      "3 0 1 2\n"
      "4 0 1 2 2\n";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  ASSERT_TRUE(points.ok()) << points.status();
  EXPECT_THAT(*points, ElementsAre(1.5f, -2.25f, 3.0f, -1.0f, 0.0f, 0.125f,
                                   100.75f, 4096.0f, -8.0f));
}

TEST(PlyAsciiTest, DoubleCoordinatesAndCrlfLineEnds) {
  const std::string ply =
      "ply\r\n"
      "format ascii 1.0\r\n"
      "element vertex 2\r\n"
      "property double x\r\n"
      "property double y\r\n"
      "property double z\r\n"
      "end_header\r\n"
      "0.1 0.2 0.3\r\n"
      "-1e3 2.5e-1 7\r\n"
      "\r\n";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  ASSERT_TRUE(points.ok()) << points.status();
  EXPECT_THAT(*points, ElementsAre(0.1f, 0.2f, 0.3f, -1000.0f, 0.25f, 7.0f));
}

TEST(PlyAsciiTest, EmptyVertexElementGivesNoPoints) {
  const std::string ply =
      "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
      "property float y\nproperty float z\nend_header\n";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  ASSERT_TRUE(points.ok()) << points.status();
  EXPECT_TRUE(points->empty());
}

constexpr char kAsciiHeader[] =
    "ply\n"                 // 1
    "format ascii 1.0\n"    // 2
    "element vertex 3\n"    // 3
    "property float x\n"    // 4
    "property float y\n"    // 5
    "property float z\n"    // 6
    "property uchar red\n"  // 7
    "end_header\n";         // 8

TEST(PlyAsciiTest, MissingValueNamesLineAndProperty) {
  const std::string ply = std::string(kAsciiHeader) +
                          "1 2 3 4\n"  // 9
                          "1 2\n"      // 10
                          "1 2 3 4\n";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(points.status().message(),
            "line 10: vertex[1] ends before property 'z'");
}

TEST(PlyAsciiTest, ExtraValueNamesLine) {
  const std::string ply = std::string(kAsciiHeader) +
                          "1 2 3 4\n"     // 9
                          "1 2 3 4\n"     // 10
                          "1 2 3 4 5\n";  // 11
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(), HasSubstr("line 11: vertex[2]"));
}

TEST(PlyAsciiTest, BadNumberNamesLineAndProperty) {
  const std::string ply = std::string(kAsciiHeader) +
                          "1 2 3 4\n"  // 9
                          "1 y 3 4\n"  // 10
                          "1 2 3 4\n";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(), HasSubstr("line 10"));
  EXPECT_THAT(points.status().message(), HasSubstr("'y'"));
}

TEST(PlyAsciiTest, OutOfRangeIntegerPropertyIsAnError) {
  const std::string ply = std::string(kAsciiHeader) +
                          "1 2 3 4\n"    // 9
                          "1 2 3 256\n"  // 10: red is a uchar
                          "1 2 3 4\n";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(), HasSubstr("line 10"));
  EXPECT_THAT(points.status().message(), HasSubstr("'red'"));
}

TEST(PlyAsciiTest, TruncatedDataNamesTheMissingInstance) {
  const std::string ply = std::string(kAsciiHeader) +
                          "1 2 3 4\n"   // 9
                          "1 2 3 4\n";  // 10
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(), HasSubstr("line 11"));
  EXPECT_THAT(points.status().message(), HasSubstr("vertex[2]"));
}

TEST(PlyAsciiTest, DataAfterTheLastElementIsAnError) {
  const std::string ply = std::string(kAsciiHeader) +
                          "1 2 3 4\n1 2 3 4\n1 2 3 4\n"  // 9-11
                          "\n"                           // 12
                          "5 5 5 5\n";                   // 13
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(points.status().message(), "line 13: data after the last element");
}

TEST(PlyAsciiTest, BlankLineInsideTheDataIsAnError) {
  const std::string ply = std::string(kAsciiHeader) +
                          "1 2 3 4\n"  // 9
                          "\n"         // 10
                          "1 2 3 4\n1 2 3 4\n";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(), HasSubstr("line 10"));
}

TEST(PlyAsciiTest, NonFiniteAndOverflowingCoordinatesAreErrors) {
  absl::StatusOr<std::vector<float>> nan = ParsePlyPoints(
      std::string(kAsciiHeader) + "1 2 3 4\n1 nan 3 4\n1 2 3 4\n");
  EXPECT_EQ(nan.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(nan.status().message(), "line 10: vertex[1]: y is not finite");

  absl::StatusOr<std::vector<float>> big = ParsePlyPoints(
      std::string(kAsciiHeader) + "1 2 3 4\n1 2 3 4\n1 2 1e39 4\n");
  EXPECT_EQ(big.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(big.status().message(),
            "line 11: vertex[2]: z does not fit a float");
}

// -------------------------------------------------------------- PLY header

struct HeaderCase {
  const char* name;
  std::string ply;
  const char* expected_substring;
};

class PlyHeaderErrorTest : public ::testing::TestWithParam<HeaderCase> {};

TEST_P(PlyHeaderErrorTest, IsInvalidArgumentNamingTheProblem) {
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(GetParam().ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(),
              HasSubstr(GetParam().expected_substring));
}

const char kXyzProps[] =
    "property float x\nproperty float y\nproperty float z\n";

INSTANTIATE_TEST_SUITE_P(
    Cases, PlyHeaderErrorTest,
    ::testing::Values(
        HeaderCase{"NotPly", "plx\nformat ascii 1.0\n", "line 1:"},
        HeaderCase{"Empty", "", "no end_header"},
        HeaderCase{"NoEndHeader",
                   std::string("ply\nformat ascii 1.0\nelement vertex 1\n") +
                       kXyzProps,
                   "no end_header"},
        HeaderCase{"BigEndian",
                   std::string("ply\nformat binary_big_endian 1.0\n"),
                   "line 2: format binary_big_endian is not supported"},
        HeaderCase{"UnknownFormat", "ply\nformat utf8 1.0\nend_header\n",
                   "line 2: unknown format"},
        HeaderCase{"BadVersion", "ply\nformat ascii 2.0\nend_header\n",
                   "line 2: unsupported version"},
        HeaderCase{
            "NoFormat",
            std::string("ply\nelement vertex 1\n") + kXyzProps + "end_header\n",
            "line 2: element before the format line"},
        HeaderCase{"PropertyBeforeElement",
                   "ply\nformat ascii 1.0\nproperty float x\nend_header\n",
                   "line 3: property before any element"},
        HeaderCase{"UnknownType",
                   "ply\nformat ascii 1.0\nelement vertex 1\n"
                   "property float x\nproperty real y\n",
                   "line 5: unknown property type \"real\""},
        HeaderCase{"FloatListCount",
                   std::string("ply\nformat ascii 1.0\nelement vertex 1\n") +
                       kXyzProps + "property list float int idx\n" +
                       "end_header\n",
                   "line 7: list count type \"float\" is not an integer"},
        HeaderCase{"NegativeCount",
                   std::string("ply\nformat ascii 1.0\nelement vertex -1\n") +
                       kXyzProps + "end_header\n",
                   "line 3: element vertex: count \"-1\""},
        HeaderCase{"UnknownKeyword", "ply\nformat ascii 1.0\nelemnt vertex 1\n",
                   "line 3: unknown header keyword \"elemnt\""},
        HeaderCase{"NoVertexElement",
                   "ply\nformat ascii 1.0\nelement face 0\n"
                   "property list uchar int vertex_indices\nend_header\n",
                   "no vertex element"},
        HeaderCase{"NoZ",
                   "ply\nformat ascii 1.0\ncomment c\nelement vertex 1\n"
                   "property float x\nproperty float y\nend_header\n",
                   "line 4: element vertex has no property 'z'"},
        HeaderCase{"IntegerX",
                   "ply\nformat ascii 1.0\nelement vertex 1\n"
                   "property int x\nproperty float y\nproperty float z\n"
                   "end_header\n",
                   "vertex property 'x' is int; expected float or double"},
        HeaderCase{"ListY",
                   "ply\nformat ascii 1.0\nelement vertex 1\n"
                   "property float x\nproperty list uchar float y\n"
                   "property float z\nend_header\n",
                   "vertex property 'y' is list uchar float"},
        HeaderCase{"DuplicateProperty",
                   "ply\nformat ascii 1.0\nelement vertex 1\n"
                   "property float x\nproperty float x\n",
                   "line 5: element vertex: property 'x' declared twice"},
        HeaderCase{"ElementWithoutProperties",
                   std::string("ply\nformat ascii 1.0\nelement vertex 1\n") +
                       kXyzProps + "element empty 2\nend_header\n",
                   "line 7: element empty has no properties"}),
    [](const ::testing::TestParamInfo<HeaderCase>& info) {
      return info.param.name;
    });

// -------------------------------------------------------------- PLY binary

// A binary PLY whose face element comes first (so skipping it must be
// exact), then vertices with double x, y, z among other properties, then a
// fixed-size edge element.
std::string BinaryPly(int vertices, int faces) {
  std::string ply =
      "ply\n"
      "format binary_little_endian 1.0\n"
      "comment written by the test\n"
      "element face " +
      std::to_string(faces) +
      "\n"
      "property list uchar int vertex_indices\n"
      "property uchar flags\n"
      "element vertex " +
      std::to_string(vertices) +
      "\n"
      "property double x\n"
      "property float intensity\n"
      "property double y\n"
      "property list ushort short extra\n"
      "property double z\n"
      "property uchar red\n"
      "element edge 1\n"
      "property int vertex1\n"
      "property int vertex2\n"
      "end_header\n";
  for (int f = 0; f < faces; ++f) {
    const uint8_t n = static_cast<uint8_t>(3 + f);
    Put<uint8_t>(&ply, n);
    for (int k = 0; k < n; ++k) Put<int32_t>(&ply, k);
    Put<uint8_t>(&ply, 7);
  }
  for (int v = 0; v < vertices; ++v) {
    Put<double>(&ply, 0.5 * v);                     // x
    Put<float>(&ply, 99.0f);                        // intensity
    Put<double>(&ply, -1.25 * v);                   // y
    Put<uint16_t>(&ply, static_cast<uint16_t>(v));  // extra: v shorts
    for (int k = 0; k < v; ++k) Put<int16_t>(&ply, -1);
    Put<double>(&ply, 2.0 + v);  // z
    Put<uint8_t>(&ply, 200);     // red
  }
  Put<int32_t>(&ply, 0);
  Put<int32_t>(&ply, 1);
  return ply;
}

TEST(PlyBinaryTest, ReadsDoublesAndSkipsListsAndElements) {
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(BinaryPly(3, 2));
  ASSERT_TRUE(points.ok()) << points.status();
  EXPECT_THAT(*points, ElementsAre(0.0f, 0.0f, 2.0f, 0.5f, -1.25f, 3.0f, 1.0f,
                                   -2.5f, 4.0f));
}

TEST(PlyBinaryTest, FloatCoordinates) {
  std::string ply =
      "ply\nformat binary_little_endian 1.0\nelement vertex 2\n"
      "property float x\nproperty float y\nproperty float z\n"
      "property uint label\nend_header\n";
  for (float f : {1.0f, 2.0f, 3.0f}) Put<float>(&ply, f);
  Put<uint32_t>(&ply, 5);
  for (float f : {-0.5f, 0.25f, 1e-3f}) Put<float>(&ply, f);
  Put<uint32_t>(&ply, 6);
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  ASSERT_TRUE(points.ok()) << points.status();
  EXPECT_THAT(*points, ElementsAre(1.0f, 2.0f, 3.0f, -0.5f, 0.25f, 1e-3f));
}

TEST(PlyBinaryTest, TruncatedVertexNamesInstanceAndProperty) {
  std::string ply = BinaryPly(3, 2);
  // Vertex 2: x (8) intensity (4) y (8) count (2) 2 shorts (4) z (8) red (1)
  // = 35 bytes, then the edge (8). Keeping 28 bytes of vertex 2 ends it 2
  // bytes into its z.
  ply.resize(ply.size() - 8 - (35 - 28));
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(),
              HasSubstr("binary data ends inside vertex[2], property 'z'"));
}

TEST(PlyBinaryTest, TruncatedSkippedElementNamesIt) {
  std::string ply = BinaryPly(3, 2);
  ply.resize(ply.size() - 3);  // inside the edge element
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(),
              HasSubstr("binary data ends inside edge[0]"));
}

TEST(PlyBinaryTest, CountLargerThanTheDataIsTruncation) {
  std::string ply =
      "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n"
      "property float x\nproperty float y\nproperty float z\nend_header\n";
  for (float f : {1.0f, 2.0f, 3.0f}) Put<float>(&ply, f);
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(),
              HasSubstr("binary data ends inside vertex[1], property 'x'"));
}

TEST(PlyBinaryTest, BytesAfterTheLastElementAreAnError) {
  std::string ply = BinaryPly(1, 1) + "xy";
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(points.status().message(),
              HasSubstr("2 bytes after the last element"));
}

TEST(PlyBinaryTest, NonFiniteCoordinateNamesVertex) {
  std::string ply =
      "ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
      "property float x\nproperty float y\nproperty float z\nend_header\n";
  Put<float>(&ply, 1.0f);
  Put<float>(&ply, std::numeric_limits<float>::infinity());
  Put<float>(&ply, 1.0f);
  absl::StatusOr<std::vector<float>> points = ParsePlyPoints(ply);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(points.status().message(), "vertex[0]: y is not finite");
}

// --------------------------------------------------------------------- xyz

TEST(XyzTest, CommentsBlankLinesExtraColumnsAndCrlf) {
  const std::string xyz =
      "# a scan\n"
      "\n"
      "1 2 3\n"
      "  -0.5\t0.25   7e-1 255 255 0  \n"
      "4 5 6 # trailing comment\n"
      "   # indented comment\n"
      "7 8 9\r\n"
      "10 11 12";  // no final newline
  absl::StatusOr<std::vector<float>> points = ParseXyzPoints(xyz);
  ASSERT_TRUE(points.ok()) << points.status();
  EXPECT_THAT(*points,
              ElementsAre(1.0f, 2.0f, 3.0f, -0.5f, 0.25f, 0.7f, 4.0f, 5.0f,
                          6.0f, 7.0f, 8.0f, 9.0f, 10.0f, 11.0f, 12.0f));
}

TEST(XyzTest, TooFewValuesNamesTheLine) {
  absl::StatusOr<std::vector<float>> points =
      ParseXyzPoints("# header\n1 2 3\n\n4 5 # z missing\n");
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(points.status().message(),
            "line 4: expected \"x y z\", got 2 values");
}

TEST(XyzTest, NotANumberNamesLineAndColumn) {
  absl::StatusOr<std::vector<float>> points =
      ParseXyzPoints("1 2 3\n1 2 3\n4 five 6\n");
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(points.status().message(), "line 3: y \"five\" is not a number");
}

TEST(XyzTest, NonFiniteValuesAreErrors) {
  EXPECT_EQ(ParseXyzPoints("inf 0 0\n").status().message(),
            "line 1: x is not finite");
  EXPECT_EQ(ParseXyzPoints("0 0 0\n0 0 -3e40\n").status().message(),
            "line 2: z does not fit a float");
}

TEST(XyzTest, EmptyInputGivesNoPoints) {
  absl::StatusOr<std::vector<float>> points = ParseXyzPoints("# nothing\n\n");
  ASSERT_TRUE(points.ok());
  EXPECT_TRUE(points->empty());
}

// ------------------------------------------------------------------- files

TEST(ReadPointCloudFileTest, DispatchesOnExtension) {
  const std::string xyz = WriteTemp("cloud_test.xyz", "1 2 3\n");
  absl::StatusOr<std::vector<float>> a = ReadPointCloudFile(xyz);
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_THAT(*a, ElementsAre(1.0f, 2.0f, 3.0f));

  const std::string ply = WriteTemp("cloud_test.PLY", BinaryPly(2, 0));
  absl::StatusOr<std::vector<float>> b = ReadPointCloudFile(ply);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_THAT(*b, ElementsAre(0.0f, 0.0f, 2.0f, 0.5f, -1.25f, 3.0f));
}

TEST(ReadPointCloudFileTest, ErrorsStartWithThePath) {
  const std::string bad = WriteTemp("cloud_bad.xyz", "1 2 3\n1 2\n");
  absl::StatusOr<std::vector<float>> points = ReadPointCloudFile(bad);
  EXPECT_EQ(points.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(points.status().message(),
            bad + ": line 2: expected \"x y z\", got 2 values");

  EXPECT_EQ(ReadPointCloudFile(::testing::TempDir() + "/no_such_cloud.xyz")
                .status()
                .code(),
            absl::StatusCode::kNotFound);
  const std::string pcd = WriteTemp("cloud_test.pcd", "1 2 3\n");
  EXPECT_EQ(ReadPointCloudFile(pcd).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace blindspot
