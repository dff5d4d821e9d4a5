// Scene description for the sampler: a pinhole camera, one planar area light
// and triangle meshes with a diffuse albedo (scenes/README.md documents the
// TOML format). Only sample/ reads scenes; the other stages see the light in
// the files sample writes.
#pragma once

#include <array>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "light.h"
#include "vec.h"

namespace slf {

struct Camera {
    Vec3 position{0, -5, 5}, lookAt{0, 0, 0}, up{0, 0, 1};
    double fovYDegrees = 40;
    uint32_t width = 256, height = 256;
};

struct TriangleMesh {
    std::string name;  // for messages: "object 3 (grid)" or the mesh file
    std::vector<Vec3> vertices;
    std::vector<std::array<uint32_t, 3>> triangles;
    Vec3 albedo{0.8, 0.8, 0.8};
};

struct Scene {
    std::string path;
    Camera camera;
    Light light;
    std::vector<TriangleMesh> meshes;
    uint64_t seed = 1;

    size_t TriangleCount() const;
    // Axis-aligned bounds of all geometry (for scale-relative epsilons).
    void Bounds(Vec3 *lo, Vec3 *hi) const;
};

// Parses a TOML scene; errors name file:line:column.
Scene LoadScene(const std::string &path);
Scene ParseScene(const std::string &text, const std::string &path);

// Built-in procedural generators (also used by tests).
TriangleMesh MakePlane(Vec3 centre, double sizeX, double sizeY);
TriangleMesh MakeBox(Vec3 lo, Vec3 hi);
// Parallel bars of a grid in the plane z = centre.z, bars along x (or y).
TriangleMesh MakeGrid(Vec3 centre, double sizeX, double sizeY, int bars, double barWidth, double thickness,
                      bool barsAlongX, bool crossBars);
// A uniform double in [0, 1) from one draw x of the generator: x * 2^-64
// rounded to the nearest double, or the largest double below 1 where that
// rounds to 1. This is what libstdc++'s std::uniform_real_distribution<double>
// (0, 1) returns for std::mt19937_64, but spelt out: the standard leaves that
// distribution's algorithm to the library, the generator itself is fixed.
// The random generators use it so that a seed gives the same geometry with
// any compiler and standard library.
double Uniform01(uint64_t x);
inline double Uniform01(std::mt19937_64 &rng) { return Uniform01(rng()); }
// Random leaf-like quads in a box, deterministic from the seed.
TriangleMesh MakeLeaves(Vec3 lo, Vec3 hi, int count, double leafSize, uint64_t seed);

// A tree (scenes/README.md, "tree"): a trunk and `levels` generations of
// `branches` children each, tapered tubes with `sides` sides, and `leaves`
// leaves (as in MakeLeaves) clustered round the terminal branches' ends.
// Deterministic from the seed.
struct TreeParams {
    Vec3 base{0, 0, 0};     // foot of the trunk
    double height = 2;      // sum of the nominal segment lengths from foot to tip
    double radius = 0.08;   // trunk radius at the foot
    int levels = 4;         // generations of branches above the trunk
    int branches = 3;       // children per branch
    double angleDegrees = 35;  // nominal tilt of a child from its parent
    int leaves = 20000;
    double leafSize = 0.02;
    int sides = 8;
    uint64_t seed = 1;
};
// The tree's shape constants (scenes/README.md gives the formulas).
constexpr double kTreeLengthRatio = 0.7;  // nominal child length / parent length
constexpr double kTreeTaper = 0.7;        // end radius / start radius of a segment
constexpr double kTreeChildRadius = 0.85;  // child start radius / parent end radius
constexpr double kTreeTropism = 0.3;      // upward pull added to a child's direction
TriangleMesh MakeTree(const TreeParams &params);
// Triangles MakeTree makes: segments (3 sides - 2) + (sides - 2) + 2 leaves,
// with segments = 1 + b + b^2 + ... + b^levels (b = branches).
size_t TreeTriangleCount(const TreeParams &params);
// A heightfield over the rectangle centre +- size / 2 with n x n cells
// (2 n^2 triangles): a paraboloid of height `curvature` plus the mean of
// kTerrainWaves seeded sinusoids of amplitude `displacement` (README).
constexpr int kTerrainWaves = 8;
TriangleMesh MakeTerrain(Vec3 centre, double sizeX, double sizeY, int n, double curvature, double displacement,
                         double frequency, uint64_t seed);

// Reads an OBJ, PLY, OFF or STL file as a triangle soup (polygons fanned
// into triangles). Implemented with CGAL in meshio.cpp.
TriangleMesh ReadMeshFile(const std::string &path);

// Drops degenerate (zero-area) triangles, returns how many were dropped;
// fails on non-finite vertices.
size_t CleanMesh(TriangleMesh &mesh);

}  // namespace slf
