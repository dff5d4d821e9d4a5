// The scene parser: malformed and degenerate input gives an slf::Error naming
// file:line:column, never a crash (METHOD-independent; see scenes/README.md).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <string>

#include "error.h"
#include "scene.h"

namespace {

using namespace slf;

const char *kMinimal = R"(
[camera]
position = [0.0, -5.0, 5.0]
look_at = [0.0, 0.0, 0.0]

[light]
centre = [0.0, 0.0, 4.0]
normal = [0.0, 0.0, -1.0]
radius = 0.5
)";

std::string ErrorOf(const std::string &text) {
    try {
        ParseScene(text, "test.toml");
    } catch (const Error &e) {
        return e.what();
    }
    return "";
}

TEST(Scene, MinimalSceneParses) {
    Scene s = ParseScene(kMinimal, "test.toml");
    EXPECT_EQ(s.light.shape, LightShape::Disc);
    EXPECT_DOUBLE_EQ(s.light.sigma, 0.25);  // the paper's profile: sigma = radius / 2
    EXPECT_TRUE(s.light.Validate().empty());
    EXPECT_TRUE(s.meshes.empty());
}

// Found by fuzzing: toml++ asserted on these instead of reporting an error.
TEST(Scene, MalformedTomlIsAnErrorNotAnAbort) {
    for (const char *text : {"[\n", "[", "[ \n", "[[\n", "[.\n", "a.\n"}) {
        const std::string e = ErrorOf(text);
        EXPECT_NE(e.find("test.toml:1:"), std::string::npos) << text << " gave: " << e;
    }
}

// Found by fuzzing: toml++ reached __builtin_unreachable on some non-ASCII
// characters outside comments and strings; they are refused first.
TEST(Scene, NonAsciiOnlyInCommentsAndStrings) {
    EXPECT_NE(ErrorOf("\xcc\xa3").find("test.toml:1:1: non-ASCII"), std::string::npos);
    EXPECT_NE(ErrorOf("seed = 1\na\xcc\xa3 = 1\n").find("test.toml:2:2: non-ASCII"), std::string::npos);
    EXPECT_EQ(ErrorOf(std::string("# 30\xc2\xb0, \xc3\x97 \xcc\xa3\n") + kMinimal), "");
    EXPECT_EQ(ErrorOf(std::string(kMinimal) + "[[object]]\ntype = \"plane\"  # \xcc\xa3\nsize = [1.0, 1.0]\n"), "");
    // Inside strings toml++ handles them; the value is then checked as usual.
    EXPECT_NE(ErrorOf(std::string(kMinimal) + "[[object]]\ntype = \"pl\xcc\xa3ne\"\n").find("expected one of"),
              std::string::npos);
    EXPECT_NE(ErrorOf("a = \"\"\"x\n\xcc\xa3\"\"\"\nb \xcc\xa3").find("test.toml:3:3: non-ASCII"), std::string::npos);
}

TEST(Scene, UnknownKeysAndBadValuesNameLineAndColumn) {
    EXPECT_NE(ErrorOf(std::string(kMinimal) + "zoom = 2\n").find("unknown key 'zoom'"), std::string::npos);
    const std::string e = ErrorOf(std::string(kMinimal) + "[[object]]\ntype = \"grid\"\nsize = [1.0, 1.0]\nbars = -3\n");
    EXPECT_NE(e.find("test.toml:13:"), std::string::npos) << e;
    EXPECT_NE(e.find("'bars'"), std::string::npos) << e;
    EXPECT_NE(ErrorOf(std::string(kMinimal) + "[[object]]\ntype = \"plane\"\nsize = [nan, 1.0]\n").find("finite"),
              std::string::npos);
    EXPECT_NE(ErrorOf(std::string(kMinimal) + "[[object]]\ntype = \"leaves\"\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, "
                                              "1.0, 1.0]\ncount = 2000000000\n")
                  .find("out of range"),
              std::string::npos);
}

TEST(Scene, HugeResolutionIsRefused) {
    std::string text = kMinimal;
    text.insert(text.find("[light]"), "resolution = [65536, 65536]\n");
    EXPECT_NE(ErrorOf(text).find("exceeds"), std::string::npos);
}

TEST(Scene, DegenerateTrianglesAreDroppedAndNaNVerticesRefused) {
    TriangleMesh m;
    m.name = "mesh";
    m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {2, 0, 0}};
    m.triangles = {{0, 1, 2}, {0, 1, 3}, {0, 0, 2}};  // the last two have zero area
    EXPECT_EQ(CleanMesh(m), 2u);
    ASSERT_EQ(m.triangles.size(), 1u);
    m.vertices.push_back({NAN, 0, 0});
    EXPECT_THROW(CleanMesh(m), Error);
    TriangleMesh bad;
    bad.name = "bad";
    bad.vertices = {{0, 0, 0}};
    bad.triangles = {{0, 0, 7}};
    EXPECT_THROW(CleanMesh(bad), Error);
}

TEST(Scene, MeshFileMustBeARegularFile) {
    EXPECT_THROW(ReadMeshFile("/nonexistent.obj"), Error);
    EXPECT_THROW(ReadMeshFile("/dev/zero"), Error);  // would read forever
    EXPECT_THROW(ReadMeshFile("/tmp"), Error);
    TriangleMesh m = ReadMeshFile("tests/data/occluder.obj");
    EXPECT_EQ(m.vertices.size(), 8u);
    EXPECT_EQ(m.triangles.size(), 8u);  // four quads fanned into triangles
}

// ---- procedural generators ----

void ExpectNear(Vec3 v, double x, double y, double z) {
    // Not exact: the formulas are exact, but libm's sin and cos and fused
    // multiply-adds may differ in the last bits on other platforms.
    EXPECT_NEAR(v.x, x, 1e-12);
    EXPECT_NEAR(v.y, y, 1e-12);
    EXPECT_NEAR(v.z, z, 1e-12);
}

TEST(Scene, Uniform01IsInUnitIntervalAndMatchesLibstdcxx) {
    std::mt19937_64 a(42), b(42);
    std::uniform_real_distribution<double> u(0, 1);
    for (int i = 0; i < 100000; ++i) {
        const double x = Uniform01(a);
        EXPECT_GE(x, 0.0);
        EXPECT_LT(x, 1.0);
#ifdef __GLIBCXX__
        ASSERT_EQ(x, u(b));  // the leaves kept their geometry when MakeLeaves moved to Uniform01
#endif
    }
    EXPECT_EQ(Uniform01(uint64_t(0)), 0.0);
    EXPECT_EQ(Uniform01(uint64_t(1) << 63), 0.5);
    // The top 1024 outputs round to 2^64; they give the largest double below 1.
    EXPECT_EQ(Uniform01(~uint64_t(0)), std::nextafter(1.0, 0.0));
    EXPECT_EQ(Uniform01(~uint64_t(0) - 1023), std::nextafter(1.0, 0.0));
    EXPECT_LT(Uniform01(~uint64_t(0) - 1024 - 1023), 1.0);
}

// Pinned values: scenes/README.md gives the formulas; a change here is a
// change of the documented geometry (and of every scene that uses it).
TEST(Scene, GeneratorsMatchPinnedVertices) {
    TriangleMesh leaves = MakeLeaves({0, 0, 0}, {1, 1, 1}, 3, 0.05, 7);
    ExpectNear(leaves.vertices[0], 0.81523568871667529, 0.97666987707024011, 0.10386876796248004);
    ExpectNear(leaves.vertices[5], 0.72365280901588036, 0.62427853845492909, 0.39271369172691156);
    ExpectNear(leaves.vertices[11], 0.6434116109286887, 0.30353938557912796, 0.10177402405088001);
}

}  // namespace
