// Error metrics and PNG previews for comparing V images (used by the demo,
// the tests and the report; not part of the three-stage pipeline).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace slf {

struct ErrorMetrics {
    uint64_t pixels = 0;
    double rmse = 0, maxAbs = 0, p99 = 0, fracOver5 = 0, meanAbs = 0;
};

// Metrics of |test - ref| over pixels where mask != 0 (all if mask empty).
// Non-finite values in test count as an error of 1 and are flagged.
ErrorMetrics CompareImages(const std::vector<float> &ref, const std::vector<float> &test,
                           const std::vector<float> &mask, uint64_t *nonFinite = nullptr);

// 8-bit PNG, 1 (gray) or 3 (RGB) channels, values in [0, 1] (clamped),
// written atomically.
void WritePng(const std::string &path, uint32_t width, uint32_t height, int channels, const std::vector<float> &data);

// Encodes linear [0, 1] as sRGB.
float LinearToSrgb(float v);

// Colour heat map of errors: 0 black -> red -> yellow -> white at `full`.
std::vector<float> HeatMap(const std::vector<float> &absError, float full);

}  // namespace slf
