#include "imagetools.h"

#include <png.h>

#include <algorithm>
#include <cmath>

#include "error.h"
#include "io.h"

namespace slf {

ErrorMetrics CompareImages(const std::vector<float> &ref, const std::vector<float> &test,
                           const std::vector<float> &mask, uint64_t *nonFinite) {
    if (ref.size() != test.size() || (!mask.empty() && mask.size() != ref.size()))
        Fail("images to compare differ in size (%zu, %zu, mask %zu)", ref.size(), test.size(), mask.size());
    ErrorMetrics m;
    std::vector<double> errs;
    errs.reserve(ref.size());
    uint64_t bad = 0;
    double sum2 = 0, sum1 = 0;
    for (size_t i = 0; i < ref.size(); ++i) {
        if (!mask.empty() && mask[i] == 0) continue;
        double e = std::isfinite(test[i]) && std::isfinite(ref[i]) ? std::fabs(double(test[i]) - ref[i]) : 1.0;
        if (!std::isfinite(test[i])) ++bad;
        errs.push_back(e);
        sum2 += e * e;
        sum1 += e;
        m.maxAbs = std::max(m.maxAbs, e);
        if (e > 0.05) m.fracOver5 += 1;
    }
    if (nonFinite) *nonFinite = bad;
    m.pixels = errs.size();
    if (errs.empty()) return m;
    m.rmse = std::sqrt(sum2 / errs.size());
    m.meanAbs = sum1 / errs.size();
    m.fracOver5 /= errs.size();
    // 99th percentile: the smallest error that at least 99% of pixels do not exceed.
    size_t k = size_t(std::ceil(0.99 * errs.size())) - 1;
    std::nth_element(errs.begin(), errs.begin() + k, errs.end());
    m.p99 = errs[k];
    return m;
}

float LinearToSrgb(float v) {
    v = std::clamp(v, 0.0f, 1.0f);
    return v <= 0.0031308f ? 12.92f * v : 1.055f * std::pow(v, 1 / 2.4f) - 0.055f;
}

std::vector<float> HeatMap(const std::vector<float> &err, float full) {
    std::vector<float> rgb(err.size() * 3);
    for (size_t i = 0; i < err.size(); ++i) {
        float t = std::clamp(err[i] / full, 0.0f, 1.0f) * 3;
        rgb[3 * i] = std::min(t, 1.0f);
        rgb[3 * i + 1] = std::clamp(t - 1, 0.0f, 1.0f);
        rgb[3 * i + 2] = std::clamp(t - 2, 0.0f, 1.0f);
    }
    return rgb;
}

namespace {
void PngWriteData(png_structp png, png_bytep data, png_size_t length) {
    static_cast<OutputFile *>(png_get_io_ptr(png))->Write(data, length);
}
void PngFlush(png_structp) {}
void PngError(png_structp, png_const_charp msg) { throw Error(std::string("libpng: ") + msg); }
void PngWarning(png_structp, png_const_charp) {}
}  // namespace

void WritePng(const std::string &path, uint32_t width, uint32_t height, int channels, const std::vector<float> &data) {
    if (data.size() != size_t(width) * height * channels) Fail("internal: PNG data size mismatch");
    OutputFile out(path);
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, PngError, PngWarning);
    png_infop info = png ? png_create_info_struct(png) : nullptr;
    if (!png || !info) Fail("%s: libpng initialisation failed", path.c_str());
    std::vector<uint8_t> row(size_t(width) * channels);
    try {
        png_set_write_fn(png, &out, PngWriteData, PngFlush);
        png_set_IHDR(png, info, width, height, 8, channels == 3 ? PNG_COLOR_TYPE_RGB : PNG_COLOR_TYPE_GRAY,
                     PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
        png_write_info(png, info);
        for (uint32_t y = 0; y < height; ++y) {
            for (size_t k = 0; k < row.size(); ++k) {
                float v = data[size_t(y) * row.size() + k];
                row[k] = uint8_t(std::lround(std::clamp(std::isfinite(v) ? v : 1.0f, 0.0f, 1.0f) * 255));
            }
            png_write_row(png, row.data());
        }
        png_write_end(png, nullptr);
    } catch (const Error &e) {
        png_destroy_write_struct(&png, &info);
        Fail("%s: %s", path.c_str(), e.what());
    }
    png_destroy_write_struct(&png, &info);
    out.Commit();
}

}  // namespace slf
