// OpenEXR images of named float channels, and the receivers G-buffer
// (formats/RECEIVERS.md). Everything is written through OutputFile (atomic,
// "-" = stdout) and read with checks that name the file.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "io.h"
#include "light.h"

namespace slf {

struct FloatImage {
    uint32_t width = 0, height = 0;
    // Channel name -> width*height values, row-major, top row first.
    std::map<std::string, std::vector<float>> channels;
    std::map<std::string, std::string> stringAttributes;

    const std::vector<float> &Channel(const std::string &name, const std::string &fileName) const;
    bool Has(const std::string &name) const { return channels.count(name) != 0; }
};

// Writes all channels as 32-bit float, ZIP compressed. Light, if given, is
// stored as slf.light* attributes.
void WriteExr(const std::string &path, const FloatImage &image, const Light *light = nullptr);
// Writes into an open output without committing it (for tools that commit
// several outputs only once all are written).
void WriteExr(OutputFile &out, const FloatImage &image, const Light *light = nullptr);
// Reads every channel as float. If light is non-null and the file has the
// slf.light* attributes, they are decoded into *light and *hasLight set.
FloatImage ReadExr(const std::string &path, Light *light = nullptr, bool *hasLight = nullptr);

// The receivers G-buffer: one receiver per pixel (the first hit of the
// camera ray through the pixel centre).
struct Receivers {
    uint32_t width = 0, height = 0;
    Light light;
    std::vector<float> mask;  // A: 1 where a surface was hit, else 0
    std::vector<float> P[3], N[3], albedo[3];
    std::vector<float> footprint[2];  // pixel footprint along light axes e1, e2

    void Resize(uint32_t w, uint32_t h);
    bool Hit(size_t i) const { return mask[i] > 0.5f; }
    Vec3 Position(size_t i) const { return {P[0][i], P[1][i], P[2][i]}; }
    Vec3 Normal(size_t i) const { return {N[0][i], N[1][i], N[2][i]}; }
};

void WriteReceivers(const std::string &path, const Receivers &r);
void WriteReceivers(OutputFile &out, const Receivers &r);
// Reads and validates: every channel present, the light attributes present
// and valid, finite P, N, footprint > 0 where A = 1.
Receivers ReadReceivers(const std::string &path);

}  // namespace slf
