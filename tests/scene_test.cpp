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
    // Other non-ASCII characters inside strings toml++ handles; the value is
    // then checked as usual.
    EXPECT_NE(ErrorOf(std::string(kMinimal) + "[[object]]\ntype = \"pl\xe4\xb8\xadne\"\n").find("expected one of"),
              std::string::npos);
    EXPECT_NE(ErrorOf("a = \"\"\"x\n\xe4\xb8\xad\"\"\"\nb \xcc\xa3").find("test.toml:3:3: non-ASCII"),
              std::string::npos);
}

// Found by fuzzing (CI, 2026-12-15): a bare value's look-ahead ran on through a
// quote into U+021A, which the check above took to be inside a string; and a
// line-ending backslash in a """ string makes toml++ classify the next line's
// first character (tomlplusplus issue #190). The code points toml++ 3.3 cannot
// classify are refused in every kind of string, naming their code point.
TEST(Scene, CodePointsTomlCannotClassifyAreRefusedInStrings) {
    const std::string bare_value_into_quote = "a = [-5\x01'\x07>5\xc8\x9as = 3\n";
    EXPECT_NE(ErrorOf(bare_value_into_quote).find("test.toml:1:13: character U+021A in a string"), std::string::npos)
        << ErrorOf(bare_value_into_quote);
    EXPECT_NE(ErrorOf("s = \"\"\"\\\n\xc2\xa7\"\"\"\n").find("test.toml:2:1: character U+00A7"), std::string::npos);
    EXPECT_NE(ErrorOf("s = '\xe3\x80\x81'\n").find("U+3001"), std::string::npos);
    // A backslash does not hide the character after it (fuzzing, 2026-12-16).
    EXPECT_NE(ErrorOf("\"\"\"a\\\xef\xbb\xb7 b\"\n").find("1:6: character U+FEF7"), std::string::npos);
    EXPECT_NE(ErrorOf("s = \"\\\xc2\xa7\"\n").find("1:7: character U+00A7"), std::string::npos);
    EXPECT_NE(ErrorOf("s = '''\xef\xbb\xbe'''\n").find("U+FEFE"), std::string::npos);
    EXPECT_NE(ErrorOf("s = \"\xc2\xa1\"\n").find("write it as \\u00A1"), std::string::npos);
    // Just outside the ranges, and U+3000, toml++ classifies correctly.
    for (const char *ok : {"\xc2\xa0", "\xd2\x9a", "\xe3\x80\x80", "\xe3\x81\x98", "\xef\xbb\xbf", "\xe2\xb1\x9d"})
        EXPECT_NE(ErrorOf(std::string("s = \"") + ok + "\"\n").find("1:1: unknown key 's'"), std::string::npos) << ok;
    // The escape the message suggests works, and the characters stay welcome in comments.
    EXPECT_NE(ErrorOf("s = \"\\u00A7\"  # \xc2\xa7 \xc8\x9a\n").find("1:1: unknown key 's'"), std::string::npos);
    EXPECT_EQ(ErrorOf(std::string("# \xc2\xa7 \xc8\x9a\n") + kMinimal), "");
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

// ---- procedural generators: leaves, tree, terrain ----

std::string WithObject(const std::string &object) { return std::string(kMinimal) + "[[object]]\n" + object; }

bool SameVertices(const TriangleMesh &a, const TriangleMesh &b) {
    if (a.vertices.size() != b.vertices.size() || a.triangles != b.triangles) return false;
    for (size_t i = 0; i < a.vertices.size(); ++i)
        for (int k = 0; k < 3; ++k)
            if (a.vertices[i][k] != b.vertices[i][k]) return false;
    return true;
}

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
    TreeParams p;
    p.levels = 2;
    p.branches = 3;
    p.leaves = 5;
    p.seed = 3;
    TriangleMesh tree = MakeTree(p);
    ASSERT_EQ(tree.vertices.size(), 228u);  // 13 segments of 16 vertices, 5 leaves of 4
    ExpectNear(tree.vertices[0], 0, 0.08, 0);
    ExpectNear(tree.vertices[17], -0.033244267180984687, 0.030261415700440764, 0.92888890720853801);
    ExpectNear(tree.vertices[40], 0.22907328475221336, -0.37345173445909879, 1.7643165139735091);
    ExpectNear(tree.vertices[227], 0.24347257494076638, 0.20596190210835721, 1.5787029878921868);
    TriangleMesh terrain = MakeTerrain({1, 2, 3}, 4, 2, 4, 0.5, 0.1, 3, 9);
    ExpectNear(terrain.vertices[0], -1, 1, 2.5083947473956352);
    ExpectNear(terrain.vertices[12], 1, 2, 3.5037702393708772);
    ExpectNear(terrain.vertices[24], 3, 3, 2.5106963121173647);
}

TEST(Scene, TreeTriangleCount) {
    for (int levels : {1, 2, 3})
        for (int branches : {2, 3, 5})
            for (int sides : {3, 8})
                for (int leaves : {0, 7, 100}) {
                    TreeParams p;
                    p.levels = levels;
                    p.branches = branches;
                    p.sides = sides;
                    p.leaves = leaves;
                    size_t segments = 0;
                    for (int l = 0, n = 1; l <= levels; ++l, n *= branches) segments += size_t(n);
                    const size_t expected = segments * size_t(3 * sides - 2) + size_t(sides - 2) + 2 * size_t(leaves);
                    EXPECT_EQ(TreeTriangleCount(p), expected);
                    TriangleMesh m = MakeTree(p);
                    EXPECT_EQ(m.triangles.size(), expected);
                    EXPECT_EQ(m.vertices.size(), segments * 2 * size_t(sides) + 4 * size_t(leaves));
                }
    TreeParams p;  // the defaults: 121 segments of 22 triangles, 6 for the foot, 20000 leaves
    EXPECT_EQ(TreeTriangleCount(p), 121u * 22 + 6 + 40000);
    // The largest tree the parser allows.
    p.levels = 6;
    p.branches = 6;
    p.sides = 16;
    p.leaves = 2000000;
    EXPECT_EQ(TreeTriangleCount(p), 55987u * 46 + 14 + 4000000);
    // Through the parser, with the transform and the degenerate-triangle filter.
    Scene s = ParseScene(WithObject("type = \"tree\"\nlevels = 2\nbranches = 4\nleaves = 50\nsides = 6\n"), "test.toml");
    ASSERT_EQ(s.meshes.size(), 1u);
    EXPECT_EQ(s.meshes[0].triangles.size(), 21u * 16 + 4 + 100);
}

TEST(Scene, TreeIsDeterministicFromItsSeed) {
    TreeParams p;
    p.leaves = 500;
    p.seed = 5;
    const TriangleMesh a = MakeTree(p), b = MakeTree(p);
    EXPECT_TRUE(SameVertices(a, b));
    p.seed = 6;
    EXPECT_FALSE(SameVertices(a, MakeTree(p)));
    // The default seed is the scene seed plus the object index, as for leaves.
    const std::string tree = "type = \"tree\"\nlevels = 2\nleaves = 40\n";
    Scene s = ParseScene(WithObject(tree) + "[[object]]\n" + tree + "[[object]]\n" + tree + "seed = 3\n", "test.toml");
    ASSERT_EQ(s.meshes.size(), 3u);
    EXPECT_FALSE(SameVertices(s.meshes[0], s.meshes[1]));
    EXPECT_TRUE(SameVertices(s.meshes[1], s.meshes[2]));  // seed 1 + 2 = 3
    Scene again = ParseScene(WithObject(tree) + "[[object]]\n" + tree, "test.toml");
    EXPECT_TRUE(SameVertices(s.meshes[0], again.meshes[0]));
}

TEST(Scene, TreeStaysInItsBox) {
    for (int levels : {1, 3, 5})
        for (int branches : {2, 4})
            for (uint64_t seed = 1; seed <= 4; ++seed) {
                TreeParams p;
                p.base = {1, -2, 0.5};
                p.height = 3;
                p.radius = 0.1;
                p.levels = levels;
                p.branches = branches;
                p.leaves = 300;
                p.leafSize = 0.04;
                p.seed = seed;
                const TriangleMesh m = MakeTree(p);
                // Along any path from the foot the segment lengths are at most
                // trunk * (1.3 * 0.7)^level; a leaf's centre lies within its
                // terminal branch's length of the tip, its corners within
                // 1.5 leaf_size * sqrt(1.25) of the centre.
                const double ratio = 1.3 * kTreeLengthRatio;
                const double trunk = p.height * (1 - kTreeLengthRatio) / (1 - std::pow(kTreeLengthRatio, levels + 1));
                double reach = 0;
                for (int l = 0; l <= levels; ++l) reach += trunk * std::pow(ratio, l);
                reach += trunk * std::pow(ratio, levels) + 1.5 * p.leafSize * std::sqrt(1.25) + p.radius;
                double zMin = INFINITY, zMax = -INFINITY;
                for (const Vec3 &v : m.vertices) {
                    ASSERT_LE(Length(v - p.base), reach * (1 + 1e-12));
                    zMin = std::min(zMin, v.z);
                    zMax = std::max(zMax, v.z);
                }
                // Default angle: nothing droops below the foot, and the crown
                // rises to about the height.
                EXPECT_NEAR(zMin, p.base.z, 1e-12);
                EXPECT_GT(zMax, p.base.z + 0.7 * p.height);
                // The trunk's foot ring: radius 0.1 round the base in z = base.z.
                for (int j = 0; j < p.sides; ++j) {
                    EXPECT_NEAR(m.vertices[size_t(j)].z, p.base.z, 1e-12);
                    EXPECT_NEAR(Length(m.vertices[size_t(j)] - p.base), p.radius, 1e-12);
                }
            }
}

TEST(Scene, TerrainTriangleCountAndGrid) {
    for (int n : {1, 2, 7, 64}) {
        TriangleMesh m = MakeTerrain({0, 0, 0}, 2, 3, n, 0.2, 0.05, 4, 1);
        EXPECT_EQ(m.triangles.size(), 2 * size_t(n) * size_t(n));
        EXPECT_EQ(m.vertices.size(), size_t(n + 1) * size_t(n + 1));
    }
    Scene s = ParseScene(WithObject("type = \"terrain\"\nsize = [4.0, 2.0]\nresolution = 10\ncurvature = -0.3\n"),
                         "test.toml");
    EXPECT_EQ(s.meshes[0].triangles.size(), 200u);
    s = ParseScene(WithObject("type = \"terrain\"\nsize = [4.0, 2.0]\n"), "test.toml");
    EXPECT_EQ(s.meshes[0].triangles.size(), 2u * 256 * 256);  // the default resolution
}

TEST(Scene, TerrainIsDeterministicAndBounded) {
    const Vec3 c{0.5, -1, 2};
    for (double curvature : {0.0, 0.4, -0.7})
        for (uint64_t seed : {1, 2, 99}) {
            const double sx = 6, sy = 4, displacement = 0.08;
            const TriangleMesh m = MakeTerrain(c, sx, sy, 40, curvature, displacement, 3, seed);
            EXPECT_TRUE(SameVertices(m, MakeTerrain(c, sx, sy, 40, curvature, displacement, 3, seed)));
            EXPECT_FALSE(SameVertices(m, MakeTerrain(c, sx, sy, 40, curvature, displacement, 3, seed + 1)));
            double hMax = 0;
            for (const Vec3 &v : m.vertices) {
                EXPECT_LE(std::fabs(v.z - c.z), std::fabs(curvature) + displacement + 1e-12);
                EXPECT_GE(v.x, c.x - sx / 2 - 1e-12);
                EXPECT_LE(v.x, c.x + sx / 2 + 1e-12);
                EXPECT_GE(v.y, c.y - sy / 2 - 1e-12);
                EXPECT_LE(v.y, c.y + sy / 2 + 1e-12);
                // Minus the paraboloid, what is left is the displacement.
                const double X = 2 * (v.x - c.x) / sx, Y = 2 * (v.y - c.y) / sy;
                const double h = v.z - c.z - curvature * (1 - X * X - Y * Y);
                EXPECT_LE(std::fabs(h), displacement + 1e-12);
                hMax = std::max(hMax, std::fabs(h));
            }
            EXPECT_GT(hMax, 0.3 * displacement);  // the displacement is there
        }
    // Without displacement the seed does not matter and the surface is the paraboloid.
    const TriangleMesh a = MakeTerrain(c, 2, 2, 4, 0.5, 0, 3, 1), b = MakeTerrain(c, 2, 2, 4, 0.5, 0, 3, 2);
    EXPECT_TRUE(SameVertices(a, b));
    EXPECT_DOUBLE_EQ(a.vertices[12].z, c.z + 0.5);  // the centre
    EXPECT_DOUBLE_EQ(a.vertices[0].z, c.z - 0.5);   // a corner
    EXPECT_DOUBLE_EQ(a.vertices[2].z, c.z);         // the middle of an edge
}

TEST(Scene, TreeAndTerrainKeysAreChecked) {
    auto expectError = [](const std::string &object, const std::string &position, const std::string &what) {
        const std::string e = ErrorOf(WithObject(object));
        EXPECT_NE(e.find("test.toml:" + position), std::string::npos) << object << " gave: " << e;
        EXPECT_NE(e.find(what), std::string::npos) << object << " gave: " << e;
    };
    // kMinimal has 9 lines and the [[object]] header is line 10.
    expectError("type = \"tree\"\nheigth = 2.0\n", "12:1:", "unknown key 'heigth' in object 1 (type \"tree\"; allowed:");
    expectError("type = \"tree\"\nlevels = 7\n", "12:10:", "'levels' = 7 out of range [1, 6]");
    expectError("type = \"tree\"\nlevels = 0\n", "12:10:", "out of range");
    expectError("type = \"tree\"\nlevels = 3.0\n", "12:10:", "'levels' must be an integer");
    expectError("type = \"tree\"\nbranches = 1\n", "12:12:", "'branches' = 1 out of range [2, 6]");
    expectError("type = \"tree\"\nleaves = 2000001\n", "12:10:", "out of range [0, 2000000]");
    expectError("type = \"tree\"\nsides = 17\n", "12:9:", "out of range [3, 16]");
    expectError("type = \"tree\"\nangle = 91\n", "12:9:", "'angle' must be within (0, 90]");
    expectError("type = \"tree\"\nheight = 0\n", "12:10:", "'height' must be > 0");
    expectError("type = \"tree\"\nbase = [0.0, 1.0]\n", "12:8:", "'base' must be an array of 3 numbers");
    expectError("type = \"terrain\"\nsize = [1.0, 1.0]\nsmoothness = 1\n", "13:1:", "unknown key 'smoothness'");
    expectError("type = \"terrain\"\n", "10:1:", "missing key 'size'");
    expectError("type = \"terrain\"\nsize = [1.0, 0.0]\n", "12:8:", "terrain 'size' entries must be > 0");
    expectError("type = \"terrain\"\nsize = [1.0, 1.0]\nresolution = 2049\n", "13:14:", "out of range [1, 2048]");
    expectError("type = \"terrain\"\nsize = [1.0, 1.0]\ndisplacement = -0.1\n", "13:16:", "'displacement' must be >= 0");
    expectError("type = \"terrain\"\nsize = [1.0, 1.0]\nfrequency = 0\n", "13:13:", "'frequency' must be > 0");
    expectError("type = \"terrain\"\nsize = [1.0, 1.0]\ncurvature = inf\n", "13:13:", "finite");
    expectError("type = \"forest\"\n", "11:8:", "expected one of \"plane\", \"box\", \"grid\", \"leaves\", \"tree\", \"terrain\"");
}

// The triangle counts scenes/README.md gives for the shipped generated scenes.
TEST(Scene, ShippedGeneratedScenes) {
    for (const char *name : {"scenes/trees.toml", "scenes/trees-large.toml"}) {
        Scene s = LoadScene(name);
        EXPECT_EQ(s.TriangleCount(), 235132u) << name;
        ASSERT_EQ(s.meshes.size(), 3u);
        EXPECT_EQ(s.meshes[0].triangles.size(), 2u * 256 * 256) << name;
    }
    EXPECT_DOUBLE_EQ(LoadScene("scenes/trees-large.toml").light.halfExtent[0],
                     4 * LoadScene("scenes/trees.toml").light.halfExtent[0]);
    Scene c = LoadScene("scenes/complex.toml");
    EXPECT_EQ(c.TriangleCount(), 395222u);
    EXPECT_EQ(c.meshes[0].triangles.size(), 2u * 384 * 384);
}

}  // namespace
