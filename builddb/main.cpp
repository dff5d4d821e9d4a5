// builddb: stage 2. Sample file -> ray database; see `builddb --help`.
#include "cli.h"

#include <chrono>

#include "build.h"

using namespace slf;

int main(int argc, char **argv) {
    CLI::App app{"usage: builddb SAMPLES.bin|- -o DB.raydb [options]\n\n"
        
        "builddb: stage 2 of the shadow light field pipeline (Egan et al. 2011).\n"
        "Reads a sample file (formats/SAMPLES.md), computes each ray's light-field\n"
        "coordinates (v1, v2, y1, y2) and occluder depth d2, the global depth bounds\n"
        "[d2min, d2max] and each pixel's list of its own rays, and writes the ray\n"
        "database (formats/RAYDB.md 2.1): every pixel's first rays, then the other\n"
        "rays, each group in sample file order, and the sample file's tallies of\n"
        "own-only rays (counts, not rays). It holds no spatial index;\n"
        "reconstruct builds the one its filters need.",
        "builddb"};
    std::string input, output;
    bool quiet = false;
    app.add_option("samples", input, "Input sample file, '-' for stdin")->required();
    app.add_option("-o,--output", output, "Output ray database, '-' for stdout")->required();
    int64_t indexedPerPixel = 0;
    app.add_option("--indexed-per-pixel", indexedPerPixel,
                   "Rays per pixel that every filter gathers (its first ones in the file);\n"
                   "further rays, like sample's extra near-field rays, serve only their own\n"
                   "pixel's Monte Carlo estimate. 0 = the median count over pixels with rays")
        ->capture_default_str();
    app.add_flag("-q,--quiet", quiet, "No statistics on stderr");
    if (int status = ParseCommandLine(app, argc, argv); status >= 0) return status;
    BuildOptions opt;
    if (indexedPerPixel < 0 || indexedPerPixel > 1 << 20) return UsageError(app, "--indexed-per-pixel must be within [0, 2^20]");
    opt.indexedPerPixel = uint32_t(indexedPerPixel);
    if (input != "-" && output != "-" && input == output) {
        return UsageError(app, "input and output are the same file");
    }
    try {
        auto t0 = std::chrono::steady_clock::now();
        SampleFile sf = ReadSampleFile(input);
        auto t1 = std::chrono::steady_clock::now();
        RayDbContent db = BuildRayDatabase(sf, opt);
        auto t2 = std::chrono::steady_clock::now();
        const uint64_t bytes = WriteRayDatabase(output, db);
        auto t3 = std::chrono::steady_clock::now();
        if (!quiet) {
            auto s = [](auto a, auto b) { return std::chrono::duration<double>(b - a).count(); };
            const RayDbHeader &h = db.header;
            size_t occluded = 0;
            for (const RayRecord &r : db.records) occluded += r.d2 >= 0;
            uint64_t tallied = 0;
            for (const OwnTally &t : db.tallies) tallied += t.rays;
            fprintf(stderr,
                    "builddb: %llu samples (%llu indexed, %llu own-only, %zu occluded) and %llu tallied own-only rays "
                    "of %zu pixels, %ux%u image, d2 in [%g, %g]; "
                    "read %.3f s, build %.3f s (%.1f Msamples/s), write %.3f s, %.1f MB\n",
                    (unsigned long long)h.count, (unsigned long long)h.indexedCount,
                    (unsigned long long)(h.count - h.indexedCount), occluded, (unsigned long long)tallied,
                    db.tallies.size(), h.width, h.height, h.d2min, h.d2max,
                    s(t0, t1), s(t1, t2), h.count / std::max(s(t1, t2), 1e-9) / 1e6, s(t2, t3), double(bytes) / 1e6);
        }
    } catch (const std::exception &e) {
        fprintf(stderr, "builddb: %s\n", e.what());
        return 1;
    }
    return 0;
}
