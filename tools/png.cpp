// slf-png: PNG preview of an OpenEXR channel (V, or the shaded RGB).
#include "cli.h"

#include <algorithm>
#include <cmath>

#include "exr.h"
#include "imagetools.h"

using namespace slf;

int main(int argc, char **argv) {
    CLI::App app{"usage: slf-png IN.exr OUT.png [--channel V | --rgb] [--exposure X]\n\n"
        "slf-png: 8-bit sRGB PNG preview of an OpenEXR image: a single channel (default V,\n"
                 "shown as grey 0..1) or --rgb (R G B scaled so the 99.5th percentile is white).",
                 "slf-png"};
    std::string in, out, channel = "V";
    bool rgb = false;
    double exposure = 0;
    app.add_option("input", in, "Input OpenEXR")->required();
    app.add_option("output", out, "Output PNG")->required();
    app.add_option("--channel", channel, "Channel shown in grey")->capture_default_str();
    app.add_flag("--rgb", rgb, "Show R G B instead of one channel");
    app.add_option("--exposure", exposure, "Scale for --rgb (0 = automatic)")->capture_default_str();
    if (int status = ParseCommandLine(app, argc, argv); status >= 0) return status;
    if (rgb && app.count("--channel")) {
        fprintf(stderr, "slf-png: give --channel or --rgb, not both\n");
        return 2;
    }
    try {
        FloatImage img = ReadExr(in);
        const size_t n = size_t(img.width) * img.height;
        if (!rgb) {
            const auto &c = img.Channel(channel, in);
            std::vector<float> g(n);
            for (size_t i = 0; i < n; ++i) g[i] = LinearToSrgb(c[i]);
            WritePng(out, img.width, img.height, 1, g);
            return 0;
        }
        const auto &R = img.Channel("R", in), &G = img.Channel("G", in), &B = img.Channel("B", in);
        double scale = exposure;
        if (scale <= 0) {
            std::vector<float> lum;
            for (size_t i = 0; i < n; ++i)
                if (std::isfinite(R[i])) lum.push_back(std::max({R[i], G[i], B[i]}));
            float top = 1;
            if (!lum.empty()) {
                size_t k = std::min(lum.size() - 1, size_t(0.995 * lum.size()));
                std::nth_element(lum.begin(), lum.begin() + k, lum.end());
                top = lum[k] > 0 ? lum[k] : 1;
            }
            scale = 1.0 / top;
        }
        std::vector<float> px(3 * n);
        for (size_t i = 0; i < n; ++i) {
            px[3 * i] = LinearToSrgb(float(R[i] * scale));
            px[3 * i + 1] = LinearToSrgb(float(G[i] * scale));
            px[3 * i + 2] = LinearToSrgb(float(B[i] * scale));
        }
        WritePng(out, img.width, img.height, 3, px);
    } catch (const std::exception &e) {
        fprintf(stderr, "slf-png: %s\n", e.what());
        return 1;
    }
    return 0;
}
