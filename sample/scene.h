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

// Reads an OBJ, PLY, OFF or STL file as a triangle soup (polygons fanned
// into triangles). Implemented with CGAL in meshio.cpp.
TriangleMesh ReadMeshFile(const std::string &path);

// Drops degenerate (zero-area) triangles, returns how many were dropped;
// fails on non-finite vertices.
size_t CleanMesh(TriangleMesh &mesh);

}  // namespace slf
