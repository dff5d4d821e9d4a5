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
        "[d2min, d2max] and a grid index over (y1, y2) x (v1, v2), and writes the ray\n"
        "database (formats/RAYDB.md).",
        "builddb"};
    std::string input, output, grid;
    double occupancy = 2;
    int64_t seed = 1;
    bool quiet = false;
    app.add_option("samples", input, "Input sample file, '-' for stdin")->required();
    app.add_option("-o,--output", output, "Output ray database, '-' for stdout")->required();
    app.add_option("--cell-occupancy", occupancy, "Target mean samples per grid cell")->capture_default_str();
    app.add_option("--grid", grid, "Explicit grid size N1xN2 over (v1, v2), instead of --cell-occupancy");
    std::string lightCells;
    int64_t indexedPerPixel = 0;
    app.add_option("--indexed-per-pixel", indexedPerPixel,
                   "Rays per pixel that enter the grid (its first ones in the file); further\n"
                   "rays, like sample's extra near-field rays, serve only their own pixel's\n"
                   "Monte Carlo estimate. 0 = the median count over pixels with rays")
        ->capture_default_str();
    app.add_option("--light-cells", lightCells,
                   "Cells M1xM2 over the light (y1, y2), each with its own v grid; 1x1 is the\n"
                   "paper's 2D grid over (v1, v2). Default: 8x8 from 65536 samples, fewer below");
    app.add_option("--seed", seed, "Seed of the in-cell shuffle")->capture_default_str();
    app.add_flag("-q,--quiet", quiet, "No statistics on stderr");
    if (int status = ParseCommandLine(app, argc, argv); status >= 0) return status;
    BuildOptions opt;
    opt.cellOccupancy = occupancy;
    opt.shuffleSeed = uint64_t(seed);
    if (!(occupancy >= 0.01 && occupancy <= 1e6)) {
        return UsageError(app, "--cell-occupancy must be within [0.01, 1e6]");
    }
    if (!grid.empty()) {
        if (app.count("--cell-occupancy")) {
            return UsageError(app, "give --grid or --cell-occupancy, not both");
        }
        if (!ParseSize(grid, kRayDbMaxGridSide, &opt.gridN1, &opt.gridN2))
            return UsageError(app, StringPrintf("--grid must be N1xN2 with 1 <= N <= %u", kRayDbMaxGridSide));
    }
    if (indexedPerPixel < 0 || indexedPerPixel > 1 << 20) return UsageError(app, "--indexed-per-pixel must be within [0, 2^20]");
    opt.indexedPerPixel = uint32_t(indexedPerPixel);
    if (!lightCells.empty()) {
        if (!ParseSize(lightCells, kRayDbMaxLightCells, &opt.lightN1, &opt.lightN2))
            return UsageError(app, StringPrintf("--light-cells must be M1xM2 with 1 <= M <= %u", kRayDbMaxLightCells));
    }
    if (input != "-" && output != "-" && input == output) {
        return UsageError(app, "input and output are the same file");
    }
    try {
        auto t0 = std::chrono::steady_clock::now();
        SampleFile sf = ReadSampleFile(input);
        auto t1 = std::chrono::steady_clock::now();
        RayDbContent db = BuildRayDatabase(sf, opt);
        auto t2 = std::chrono::steady_clock::now();
        std::vector<uint8_t> bytes = EncodeRayDatabase(db);
        OutputFile out(output);
        out.Write(bytes.data(), bytes.size());
        out.Commit();
        auto t3 = std::chrono::steady_clock::now();
        if (!quiet) {
            auto s = [](auto a, auto b) { return std::chrono::duration<double>(b - a).count(); };
            const RayDbHeader &h = db.header;
            size_t occluded = 0;
            for (const RayRecord &r : db.records) occluded += r.d2 >= 0;
            fprintf(stderr,
                    "builddb: %llu samples (%llu in the grid, %zu occluded), %ux%u image, d2 in [%g, %g], grid %ux%u in %ux%u light cells; "
                    "read %.3f s, build %.3f s (%.1f Msamples/s), write %.3f s, %.1f MB\n",
                    (unsigned long long)h.count, (unsigned long long)h.indexedCount, occluded, h.width, h.height, h.d2min, h.d2max, h.gridN1, h.gridN2, h.lightN1, h.lightN2,
                    s(t0, t1), s(t1, t2), h.count / std::max(s(t1, t2), 1e-9) / 1e6, s(t2, t3), bytes.size() / 1e6);
        }
    } catch (const std::exception &e) {
        fprintf(stderr, "builddb: %s\n", e.what());
        return 1;
    }
    return 0;
}
