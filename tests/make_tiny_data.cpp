// Writes tests/data/tiny.slfs, the tiny sample file that formats/SAMPLES.md
// dumps byte by byte and tests/formats_test.cpp checks field by field.
// Every value is exactly representable in float/double, so the dump reads
// as round numbers. Not part of the build; compile ad hoc:
//
//   make build/libslfformats.a
//   g++ -std=c++17 -Iformats $(pkg-config --cflags OpenEXR) tests/make_tiny_data.cpp \
//       build/libslfformats.a $(pkg-config --libs OpenEXR) -o /tmp/mk
//   /tmp/mk tests/data/tiny.slfs
//   bin/builddb tests/data/tiny.slfs -o tests/data/tiny.raydb --indexed-per-pixel 1
//
// If you change a value here, regenerate both files and update the dumps in
// formats/SAMPLES.md and formats/RAYDB.md and the expectations in
// tests/formats_test.cpp.
#include <cstdio>

#include "samples.h"

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s OUTPUT.slfs\n", argv[0]);
        return 2;
    }
    slf::SampleFileHeader h;
    h.width = 2;
    h.height = 1;
    slf::Light &L = h.light;
    L.shape = slf::LightShape::Disc;
    L.profile = slf::LightProfile::Gaussian;
    L.centre = {0, 0, 4};  // 4 units above the z = 0 ground, facing down
    L.e1 = {1, 0, 0};
    L.e2 = {0, -1, 0};
    L.n = {0, 0, -1};  // e1 x e2 = n
    L.halfExtent[0] = L.halfExtent[1] = 0.5;  // radius
    L.sigma = 0.25;
    L.radiance = 2;
    // pixel, x1, x2, d1, y1, y2, d2
    const std::vector<slf::SampleRecord> records = {
        {0, 0.25f, 0.5f, 4.0f, 0.125f, -0.25f, slf::kUnoccluded},  // pixel (0,0), reached the light
        {0, 0.25f, 0.5f, 4.0f, -0.25f, 0.0f, 2.5f},                // pixel (0,0), blocked at depth 2.5
        {1, 0.75f, 0.5f, 4.0f, 0.0f, 0.25f, 1.5f},                 // pixel (1,0), blocked at depth 1.5
    };
    try {
        for (const slf::SampleRecord &r : records) {
            std::string problem = slf::CheckSampleRecord(r, h);
            if (!problem.empty()) slf::Fail("invalid record: %s", problem.c_str());
        }
        slf::WriteSampleFile(argv[1], h, records);
    } catch (const std::exception &e) {
        fprintf(stderr, "make_tiny_data: %s\n", e.what());
        return 1;
    }
    return 0;
}
