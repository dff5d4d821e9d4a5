// slf-compare: error of one V image against a reference (RMSE, maximum,
// 99th percentile, fraction of pixels off by more than 0.05).
#include "cli.h"

#include <cmath>

#include "exr.h"
#include "imagetools.h"

using namespace slf;

int main(int argc, char **argv) {
    CLI::App app{"usage: slf-compare REF.exr TEST.exr [--channel V] [--heatmap ERR.png] [--label NAME]\n\n"
        "slf-compare: error of a channel of TEST.exr against REF.exr over pixels with a receiver\n"
                 "(channel A of the reference). Prints one line: rmse max p99 frac>0.05 pixels.",
                 "slf-compare"};
    std::string refPath, testPath, channel = "V", heatmap, label;
    double full = 0.1;
    bool csv = false, check = false;
    app.add_option("reference", refPath, "Reference OpenEXR")->required();
    app.add_option("test", testPath, "OpenEXR to evaluate")->required();
    app.add_option("--channel", channel, "Channel to compare")->capture_default_str();
    app.add_option("--heatmap", heatmap, "Write |error| as a heat map PNG (white at --heat-full)");
    app.add_option("--heat-full", full, "Error shown as white in the heat map")->capture_default_str();
    app.add_option("--label", label, "Name printed at the start of the line");
    app.add_flag("--csv", csv, "Print label,rmse,max,p99,frac05,pixels as CSV");
    app.add_flag("--check", check,
                 "Also require every channel of TEST to be finite and the compared channel to\n"
                 "lie within [0, 1]; exit 1 otherwise");
    if (int status = ParseCommandLine(app, argc, argv); status >= 0) return status;
    try {
        FloatImage ref = ReadExr(refPath), test = ReadExr(testPath);
        if (ref.width != test.width || ref.height != test.height)
            Fail("%s is %ux%u but %s is %ux%u", refPath.c_str(), ref.width, ref.height, testPath.c_str(), test.width,
                 test.height);
        const auto &a = ref.Channel(channel, refPath), &b = test.Channel(channel, testPath);
        std::vector<float> mask = ref.Has("A") ? ref.Channel("A", refPath) : std::vector<float>();
        uint64_t nonFinite = 0;
        ErrorMetrics m = CompareImages(a, b, mask, &nonFinite);
        if (csv)
            printf("%s,%.6g,%.6g,%.6g,%.6g,%llu\n", label.c_str(), m.rmse, m.maxAbs, m.p99, m.fracOver5,
                   (unsigned long long)m.pixels);
        else
            printf("%s%srmse %.5f  max %.5f  p99 %.5f  frac>0.05 %.4f  pixels %llu%s\n", label.c_str(),
                   label.empty() ? "" : "  ", m.rmse, m.maxAbs, m.p99, m.fracOver5, (unsigned long long)m.pixels,
                   nonFinite ? "  NON-FINITE VALUES" : "");
        if (!heatmap.empty()) {
            std::vector<float> err(a.size());
            for (size_t i = 0; i < a.size(); ++i) err[i] = std::fabs(a[i] - b[i]);
            WritePng(heatmap, ref.width, ref.height, 3, HeatMap(err, float(full)));
        }
        if (check) {
            uint64_t bad = 0, outside = 0;
            for (const auto &[name, data] : test.channels)
                for (float v : data) bad += !std::isfinite(v);
            for (float v : b) outside += !(v >= 0 && v <= 1);
            if (bad || outside) {
                fprintf(stderr, "slf-compare: %s: %llu non-finite values, %llu values of %s outside [0, 1]\n",
                        testPath.c_str(), (unsigned long long)bad, (unsigned long long)outside, channel.c_str());
                return 1;
            }
        }
        return nonFinite ? 1 : 0;
    } catch (const std::exception &e) {
        fprintf(stderr, "slf-compare: %s\n", e.what());
        return 1;
    }
}
