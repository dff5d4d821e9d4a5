// reconstruct: stage 3. Ray database + receivers -> V and shaded image; see
// `reconstruct --help`.
#include "cli.h"
#include <tbb/global_control.h>
#include <tbb/info.h>

#include <chrono>
#include <cstdlib>
#include <cmath>
#include <memory>

#include "reconstruct.h"

using namespace slf;

namespace {

// The command line.
struct Options {
    std::string dbPath, rcPath, outPath;
    ReconstructParams params;
    DetectParams detect;
    int64_t threads = 0;
    bool quiet = false;
    bool pairChecks = true;  // formats/consistency.h before reconstructing
    bool diagnostics = false;  // every diag.* channel, not only those other tools read
    // As given (auto or a value), for slf.method.
    std::string bandlimit = "auto", maxCandidates = "auto", maxRadius = "auto", minSamples = "auto";
    std::string bounds = "local", estimator = "table", slabs = "auto", depthLayers = "auto";
    std::string filter = "sheared", aaMu = "auto", latticeTolerance = "auto";
};

// Declares the options, bound to *o.
void AddOptions(CLI::App &app, Options *o) {
    std::string &dbPath = o->dbPath, &rcPath = o->rcPath, &outPath = o->outPath;
    ReconstructParams &params = o->params;
    DetectParams &detect = o->detect;
    int64_t &threads = o->threads;
    bool &quiet = o->quiet;
    app.add_option("database", dbPath, "Ray database from builddb, '-' for stdin")->required();
    app.add_option("--receivers", rcPath, "Receivers G-buffer from sample (OpenEXR)")->required();
    app.add_option("-o,--output", outPath, "Output OpenEXR, '-' for stdout")->required();
    std::string &bandlimit = o->bandlimit, &maxCandidates = o->maxCandidates;
    app.add_option("--filter", o->filter,
                   "sheared: the sheared filter of Egan et al. 2011 over the ray database (the\n"
                   "method). axis-aligned: the axis-aligned filter of Mehta, Wang and Ramamoorthi\n"
                   "2012: each pixel's own rays give its Monte Carlo estimate, and a screen-space\n"
                   "Gaussian as wide as the penumbra of the occluder nearest the receiver averages\n"
                   "it with its neighbours' on the same surface; it also writes diag.raysWanted,\n"
                   "the rays per pixel their formula asks for (sample --rays-from), and diag.beta.\n"
                   "The sheared filter's options below do not apply to it")
        ->check(CLI::IsMember({"sheared", "axis-aligned"}))
        ->capture_default_str();
    app.add_option("--aa-mu", o->aaMu,
                   "axis-aligned: Mehta et al.'s mu >= 1, the filter narrower by 1 / mu and the\n"
                   "wanted rays more by about mu^2; auto: max(1, (rays per pixel / 16)^(1/6)), so\n"
                   "the filter narrows as rays are added")
        ->capture_default_str();
    app.add_option("--aa-max-rays", o->params.axisAligned.maxRays,
                   "axis-aligned: cap on diag.raysWanted (sample --rays-from takes at most 65536)")
        ->capture_default_str()
        ->check(CLI::Range(1.0, 65536.0));
    app.add_option("--aa-max-radius", o->params.axisAligned.maxRadiusPixels,
                   "axis-aligned: cap on the Gaussian's reach (3 deviations), in pixels")
        ->capture_default_str()
        ->check(CLI::Range(0.0, 4096.0));
    app.add_option("--bandlimit", bandlimit,
                   "Light bandlimit, wavelengths per light diameter (higher: sharper, noisier), or\n"
                   "auto: 1.9 n^(1/3) within [1, 64] for n rays per pixel in the database, so that\n"
                   "more rays give a sharper image (reconstruct prints its choice)")
        ->capture_default_str();
    app.add_option("--blend", params.shape.blend,
                   "Near field: Monte Carlo at d1 <= d2max, blended to the filter at\n"
                   "d1 = blend * d2max (1 = no blend); the filter weighs at most the share that\n"
                   "minimizes the blend's expected squared error, its bias estimated from how far it\n"
                   "is from the pixel's own rays beyond 2 standard deviations; a blended pixel whose\n"
                   "own rays differ from its filter by more than 4 takes its own rays alone")
        ->capture_default_str();
    std::string &maxRadius = o->maxRadius;
    app.add_option("--max-radius", maxRadius,
                   "Cap on the filter half-width, in pixels (the width of a thin layer's filter),\n"
                   "or auto: 22.6 n^(-1/6) within [2, 48] for n rays per pixel in the database\n"
                   "(22.6 at 1 spp, 17.9 at 4, 14.2 at 16): this many footprints along each light\n"
                   "axis, each footprint at least a quarter of the other (a wall under the light has\n"
                   "none along one axis)")
        ->capture_default_str();
    app.add_option("--own-depth-spread", params.shape.ownDepthSpread,
                   "A depth layer whose inverse slopes s = d2 / (d1 - d2) span at most this fraction\n"
                   "of their mean (a thin layer: a grid of bars) reprojects each blocked sample along\n"
                   "its own occluder depth, y' = y + s(d2) dx, instead of with the layer's mean shear;\n"
                   "unblocked samples keep the mean (so a thick layer would come out too light). At most\n"
                   "0.25 (its shear is computed to second order in the depth). The plane tables\n"
                   "(--estimator table) keep one shear. 0: every sample with the mean shear (the paper)")
        ->check(CLI::Range(0.0, 0.25))
        ->capture_default_str();
    app.add_option("--max-candidates", maxCandidates,
                   "Cap on the database records one filter draws from: a filter whose cells hold more\n"
                   "uses a uniform random subset of this size (0 = all; the cost per pixel then grows\n"
                   "with the filter's area, i.e. with the square of the resolution), or auto: 4096 n^(2/3)\n"
                   "for n rays per pixel (4096 at 1 spp, 10321 at 4, 26007 at 16)")
        ->capture_default_str();
    std::string &minSamples = o->minSamples;
    app.add_option("--min-samples", minSamples,
                   "Fewest samples a filter may hold: a filter with fewer is recomputed at 1/2, 1/4,\n"
                   "1/8 of the bandlimit until it has them (diag.widened: the factor; 0 = never), or\n"
                   "auto: 128 sqrt(n) min(1, W H / 512^2) within [32, 4096], for n rays per pixel\n"
                   "in the database and a W x H image (below 512x512 a filter of one world width\n"
                   "holds fewer samples)")
        ->capture_default_str();
    app.add_option("--tile", params.gather.tileSize, "Pixels per side of the tiles that gather their samples together")
        ->capture_default_str()
        ->check(CLI::Range(1, 64));
    app.add_option("--lattice", params.lattice.levels,
                   "Filter every 2^N-th pixel of each row and column first, then the pixels between,\n"
                   "level by level; a pixel whose four neighbours along a row or column are\n"
                   "filtered pixels of its own surface, with its depth layers and nearly its depth\n"
                   "bounds, and whose V they show nearly linear there (--lattice-tolerance) is\n"
                   "interpolated from them instead of filtered (diag.interpolated). 0: filter\n"
                   "every pixel")
        ->capture_default_str()
        ->check(CLI::Range(0, kMaxLatticeLevels));
    app.add_option("--lattice-tolerance", o->latticeTolerance,
                   "Largest error accepted from the lattice's interpolation, in V: the larger second\n"
                   "difference of the four neighbours' V over 8 (a parabola's midpoint error under\n"
                   "linear interpolation) must stay below it; or auto: 0.002 n^(-1/4) for n rays\n"
                   "per pixel in the database (0.002, 0.0014, 0.001 at 1, 4, 16), below the\n"
                   "filter's own error")
        ->capture_default_str();
    std::string &bounds = o->bounds;
    app.add_option("--bounds", bounds,
                   "Occluder depth bounds per receiver from the hits in its light frustum\n"
                   "(local) or the database's global [d2min, d2max] (global)")
        ->check(CLI::IsMember({"local", "global"}))
        ->capture_default_str();
    app.add_option("--depth-layers", o->depthLayers,
                   "Split a receiver's occluders into up to N depth layers (1 to 8) where their\n"
                   "depths have gaps (at least --layer-gap of the wedge's inverse-slope range), and\n"
                   "into slabs where a layer is still wide (--layer-slabs): one sheared filter per\n"
                   "layer, each with its own narrow wedge, and V the product of the layers'\n"
                   "transmittances per light stratum (diag.layers). 1: one filter over the whole\n"
                   "wedge, as the paper. auto: round(2 + log2 n) within [3, 5] for n indexed rays\n"
                   "per pixel (3 up to 2 spp, 4 from 3 to 5, 5 from 6)")
        ->capture_default_str();
    app.add_option("--layer-slabs", o->slabs,
                   "Also cut a layer whose wedge keeps its filter narrower than --max-radius into\n"
                   "slabs of equal inverse-slope width (a canopy's continuous depths), each with\n"
                   "its own wider filter, up to --depth-layers filters in all. auto: on from 4\n"
                   "indexed rays per pixel (each slab is a filter's cost; at 1 ray Monte Carlo\n"
                   "buys more with that time)")
        ->check(CLI::IsMember({"auto", "on", "off"}))
        ->capture_default_str();
    app.add_option("--layer-gap", params.layers.minGap,
                   "Smallest gap between depth layers, as a fraction of the wedge's range of\n"
                   "inverse slopes d2 / (d1 - d2)")
        ->capture_default_str()
        ->check(CLI::Range(0.0, 1.0));
    app.add_option("--light-strata", params.estimator.lightStrata,
                   "Post-stratify each filter's samples over the light: V is the light-weighted\n"
                   "mean over the cells of an N x N partition of the light (N = 24, 12, 6, 3, or 1:\n"
                   "the plain weighted mean) of each cell's visibility, a cell with too few samples\n"
                   "taking the nested cell around it (--cell-samples); for one filter the partition\n"
                   "is no finer than three times --cell-samples samples per cell on average. With\n"
                   "depth layers, per cell the product of the layers' transmittances")
        ->capture_default_str();
    app.add_option("--cell-samples", params.estimator.cellSamples,
                   "Fewest samples a light cell of the post-stratification holds for its own\n"
                   "visibility (else the nested cell around it: finer, less bias; coarser, less\n"
                   "noise) for a filter on its own")
        ->capture_default_str()
        ->check(CLI::Range(0.5, 1e6));
    app.add_option("--layer-cell-samples", params.estimator.layerCellSamples,
                   "The same for each depth layer of a product (finer cells are better there: the\n"
                   "product of coarse cells' means errs where the layers' patterns meet in a cell)")
        ->capture_default_str()
        ->check(CLI::Range(0.01, 1e6));
    std::string &estimator = o->estimator;
    app.add_option("--estimator", estimator,
                   "How filters at their width cap on a thin layer are evaluated: table (a\n"
                   "summed-area table over the whole database of the samples' positions on the\n"
                   "filter's plane, for the planes many filters share whose layer is at most\n"
                   "0.02 / n of the receiver depth deep at n rays per pixel: 625 lookups per\n"
                   "filter, whatever the rays and the width) or gather (every filter weighs every\n"
                   "candidate, as all other filters do: the reference, slower)")
        ->check(CLI::IsMember({"table", "gather"}))
        ->capture_default_str();
    app.add_option("--detect-radius", detect.radius,
                   "Failure detection, from probes (sample --probe-spacing): a probe whose own\n"
                   "Monte Carlo estimate differs from the filter by more than --detect-threshold\n"
                   "and 3 standard errors makes the pixels within this radius suspect\n"
                   "(diag.suspect); suspect pixels with their own rays (sample --refine) use\n"
                   "them instead of the filter (diag.routed). 0: no detection")
        ->capture_default_str();
    app.add_option("--detect-threshold", detect.threshold, "Smallest disagreement in V that flags a probe")
        ->capture_default_str();
    app.add_option("--threads", threads, "Worker threads (0 = all cores)")->capture_default_str();
    app.add_flag("-q,--quiet", quiet, "No statistics on stderr");
    app.add_flag("--diagnostics", o->diagnostics,
                 "Also write the per-pixel diagnostics diag.samples, diag.visited,\n"
                 "diag.primalScale, diag.d2min, diag.d2max, diag.blend, diag.own, diag.widened,\n"
                 "diag.layers and diag.interpolated (see the description above). Without it the\n"
                 "output holds V R G B A and only the diag.* channels another tool reads:\n"
                 "diag.suspect and diag.routed where failure detection is on (sample --refine),\n"
                 "diag.raysWanted and diag.beta of the axis-aligned filter (sample --rays-from).\n"
                 "The image is the same either way; the channels cost 40% of the write");
    app.add_flag("!--no-pair-checks", o->pairChecks,
                 "Skip the checks of the database against the receivers (formats/SAMPLES.md\n"
                 "section 4.1: records cast from their pixel's receiver, footprints in world\n"
                 "units, occluder hits consistent with the rays that cross them), for a pair you\n"
                 "know is right that a check misjudges (bin/slf-check shows what it found).\n"
                 "The image is the same either way for a pair that passes");
}

// Checks the parsed options and converts the automatic ones: -1, or the
// usage error's exit status.
int CheckOptions(CLI::App &app, Options *o) {
    ReconstructParams &params = o->params;
    DetectParams &detect = o->detect;
    const std::string &bandlimit = o->bandlimit, &maxCandidates = o->maxCandidates, &maxRadius = o->maxRadius,
                      &minSamples = o->minSamples;
    const int64_t threads = o->threads;
    const std::string &dbPath = o->dbPath, &rcPath = o->rcPath, &outPath = o->outPath;
    auto usage = [&](const std::string &message) { return UsageError(app, message); };
    params.estimator.planeTables = o->estimator == "table";
    params.layers.slabs = o->slabs == "auto" ? kAutoSlabs : o->slabs == "on";
    params.filter = o->filter == "axis-aligned" ? FilterKind::AxisAligned : FilterKind::Sheared;
    // CLI::Range lets NaN through.
    if (!(params.axisAligned.maxRays >= 1 && params.axisAligned.maxRays <= 65536))
        return usage("--aa-max-rays must be within [1, 65536]");
    if (!(params.axisAligned.maxRadiusPixels >= 0 && params.axisAligned.maxRadiusPixels <= 4096))
        return usage("--aa-max-radius must be within [0, 4096]");
    if (o->aaMu != "auto") {
        char *end = nullptr;
        params.axisAligned.mu = std::strtod(o->aaMu.c_str(), &end);
        if (end == o->aaMu.c_str() || *end || !(params.axisAligned.mu >= 1 && params.axisAligned.mu <= 1e3))
            return usage("--aa-mu must be auto or a number within [1, 1000]");
    }
    params.localBounds = o->bounds == "local";
    if (!(params.estimator.lightStrata == 1 || params.estimator.lightStrata == 3 || params.estimator.lightStrata == 6 ||
          params.estimator.lightStrata == 12 || params.estimator.lightStrata == 24))
        return usage("--light-strata must be 1, 3, 6, 12 or 24");
    if (bandlimit != "auto") {
        char *end = nullptr;
        params.shape.bandlimit = std::strtod(bandlimit.c_str(), &end);
        if (end == bandlimit.c_str() || *end || !(params.shape.bandlimit >= 1e-3 && params.shape.bandlimit <= 1e4))
            return usage("--bandlimit must be auto or a number within [0.001, 10000]");
    }
    // auto, or an integer within [0, 2^40].
    auto autoCount = [](const std::string &text, uint64_t *value) {
        if (text == "auto") return true;
        char *end = nullptr;
        const unsigned long long m = std::strtoull(text.c_str(), &end, 10);
        if (end == text.c_str() || *end || text[0] == '-' || m > (1ull << 40)) return false;
        *value = m;
        return true;
    };
    if (!autoCount(maxCandidates, &params.gather.maxCandidates))
        return usage("--max-candidates must be auto or an integer within [0, 2^40]");
    if (!autoCount(minSamples, &params.gather.minSamples))
        return usage("--min-samples must be auto or an integer within [0, 2^40]");
    if (o->depthLayers == "auto") {
        params.layers.maxLayers = kAutoDepthLayers;
    } else {
        uint64_t layers = 0;
        if (!autoCount(o->depthLayers, &layers) || layers < 1 || layers > 8)
            return usage("--depth-layers must be auto or an integer within [1, 8]");
        params.layers.maxLayers = int(layers);
    }
    if (!(params.shape.blend >= 1 && params.shape.blend <= 100)) return usage("--blend must be within [1, 100]");
    if (!(params.shape.ownDepthSpread >= 0 && params.shape.ownDepthSpread <= 0.25))
        return usage("--own-depth-spread must be within [0, 0.25]");
    if (maxRadius != "auto") {
        char *end = nullptr;
        params.shape.maxRadiusPixels = std::strtod(maxRadius.c_str(), &end);
        if (end == maxRadius.c_str() || *end || !(params.shape.maxRadiusPixels >= 0.5 && params.shape.maxRadiusPixels <= 4096))
            return usage("--max-radius must be auto or a number within [0.5, 4096]");
    }
    if (o->latticeTolerance != "auto") {
        char *end = nullptr;
        params.lattice.tolerance = std::strtod(o->latticeTolerance.c_str(), &end);
        if (end == o->latticeTolerance.c_str() || *end || !(params.lattice.tolerance >= 0 && params.lattice.tolerance <= 1))
            return usage("--lattice-tolerance must be auto or a number within [0, 1]");
    }
    if (threads < 0 || threads > 4096) return usage("--threads must be within [0, 4096]");
    if (detect.radius > 4096) return usage("--detect-radius must be within [0, 4096]");
    if (!(detect.threshold >= 0 && detect.threshold <= 1)) return usage("--detect-threshold must be within [0, 1]");
    if (rcPath == "-") return usage("--receivers must be a file");
    if (outPath != "-" && (outPath == dbPath || outPath == rcPath)) return usage("output would overwrite an input");
    return -1;
}

// Parses and checks the command line into *o: -1 to run, else the exit
// status (help, or a usage error).
int ParseOptions(int argc, char **argv, Options *o) {
    CLI::App app{"usage: reconstruct DB.raydb|- --receivers R.exr -o V.exr|- [options]\n\n"
        
        "reconstruct: stage 3 of the shadow light field pipeline (Egan et al. 2011).\n"
        "For every receiver pixel computes the sheared filter from the receiver depth d1\n"
        "and the occluder depth range [d2min, d2max], gathers the ray database samples\n"
        "inside it and writes the visible light fraction V, the shaded diffuse image\n"
        "R G B (albedo / pi * unshadowed irradiance * V), A, the failure detection's\n"
        "suspect and routed pixels (diag.suspect, diag.routed) and, with --diagnostics,\n"
        "diagnostics diag.* (samples in the filter, candidates evaluated, primalScale,\n"
        "d2min, d2max, blend weight of the filter against Monte Carlo, own rays,\n"
        "bandlimit widening, depth layers, pixels interpolated on the lattice instead of\n"
        "filtered: --lattice) as OpenEXR. With\n"
        "--filter axis-aligned it runs instead the axis-aligned filter of Mehta et al.\n"
        "2012 on the pixels' own rays, and adds diag.raysWanted (its adaptive rays per\n"
        "pixel, for sample --rays-from) and diag.beta (its width in footprints).",
        "reconstruct"};
    AddOptions(app, o);
    if (int status = ParseCommandLine(app, argc, argv); status >= 0) return status;
    return CheckOptions(app, o);
}

// slf.method: every parameter that changes the image, the automatic ones
// as resolved.
std::string MethodDescription(const Options &o, const ReconstructStats &st) {
    const ReconstructParams &used = st.params;
    const auto flag = [](const std::string &given) { return given == "auto" ? " (auto)" : ""; };
    if (used.filter == FilterKind::AxisAligned)
        return StringPrintf("axis-aligned filter (Mehta et al. 2012), mu %.4g%s, max radius %g px, max rays %g",
                            st.axisAlignedMu, flag(o.aaMu), used.axisAligned.maxRadiusPixels,
                            used.axisAligned.maxRays);
    return StringPrintf(
        "sheared filter, %s estimator, bandlimit %.4g%s, blend %g, max radius %.4g%s px, own depth spread %g, %s bounds, light strata %d, "
        "max candidates %llu%s, min samples %llu%s, tile %u, depth layers %d%s gap %g slabs %s%s cell samples %g layer cell samples %g, "
        "lattice %d tolerance %.4g%s, detect radius %u threshold %g min rays %u z %g",
        o.estimator.c_str(), used.shape.bandlimit, flag(o.bandlimit), used.shape.blend, used.shape.maxRadiusPixels,
        flag(o.maxRadius), used.shape.ownDepthSpread, o.bounds.c_str(), used.estimator.lightStrata, (unsigned long long)used.gather.maxCandidates,
        flag(o.maxCandidates), (unsigned long long)used.gather.minSamples, flag(o.minSamples), used.gather.tileSize,
        used.layers.maxLayers, flag(o.depthLayers), used.layers.minGap, used.layers.slabs > 0 ? "on" : "off", flag(o.slabs),
        used.estimator.cellSamples, used.estimator.layerCellSamples, used.lattice.levels, used.lattice.tolerance,
        flag(o.latticeTolerance), o.detect.radius, o.detect.threshold,
        o.detect.minRays, o.detect.zScore);
}

void WriteOutput(const Options &o, const RayDatabase &db, const Receivers &rc, const ReconstructStats &st,
                 ReconstructOutput &&r) {
    FloatImage img;
    img.width = rc.width;
    img.height = rc.height;
    img.stringAttributes["slf.method"] = MethodDescription(o, st);
    img.channels["V"] = std::move(r.V);
    img.channels["R"] = std::move(r.R);
    img.channels["G"] = std::move(r.G);
    img.channels["B"] = std::move(r.B);
    img.channels["A"] = std::move(r.A);
    // What other tools read: sample --refine the detection's suspect pixels,
    // sample --rays-from the axis-aligned filter's wanted rays.
    if (o.detect.radius > 0 || o.diagnostics) {
        img.channels["diag.suspect"] = std::move(r.suspect);
        img.channels["diag.routed"] = std::move(r.routed);
    }
    if (!r.raysWanted.empty()) {
        img.channels["diag.raysWanted"] = std::move(r.raysWanted);
        img.channels["diag.beta"] = std::move(r.beta);
    }
    // The rest, for people and scripts looking into a filter: 1024x1024 on
    // grids, 1 spp, the write 0.40 -> 0.23 s without them (of a 2.7 s run).
    if (o.diagnostics) {
        img.channels["diag.samples"] = std::move(r.samples);
        img.channels["diag.visited"] = std::move(r.visited);
        img.channels["diag.primalScale"] = std::move(r.primalScale);
        img.channels["diag.d2min"] = std::move(r.d2min);
        img.channels["diag.d2max"] = std::move(r.d2max);
        img.channels["diag.blend"] = std::move(r.blend);
        img.channels["diag.own"] = std::move(r.own);
        img.channels["diag.widened"] = std::move(r.widened);
        img.channels["diag.layers"] = std::move(r.layers);
        if (st.params.filter == FilterKind::Sheared) img.channels["diag.interpolated"] = std::move(r.interpolated);
    }
    WriteExr(o.outPath, img, &db.Header().light);
}

void PrintStatistics(const ReconstructStats &st, double tLoad, double tWrite) {
    if (st.params.filter == FilterKind::AxisAligned) {
        fprintf(stderr,
                "reconstruct: axis-aligned filter: %llu receivers, %llu filtered; %.3g indexed rays per pixel; mu "
                "%.4g; the formula asks for %.1f rays per pixel on average where occluders are; load %.3f s, "
                "filter %.3f s, write %.3f s\n",
                (unsigned long long)st.pixels, (unsigned long long)st.filtered, st.raysPerPixel, st.axisAlignedMu,
                st.meanRaysWanted, tLoad, st.seconds, tWrite);
        return;
    }
    fprintf(stderr,
            "reconstruct: %llu receivers (%llu filtered, %llu of them interpolated on the lattice, %llu near-field "
            "blend (%llu on their own rays alone, which contradicted their filter), %llu fallbacks, %llu unlit); "
            "%.1f samples in filter and %.1f candidates evaluated per filter evaluated (%.1f%% inside), "
            "%.1f ns per candidate, %.1f records read per filter evaluated; load %.3f s, filter %.3f s, "
            "write %.3f s\n",
            (unsigned long long)st.pixels, (unsigned long long)st.filtered, (unsigned long long)st.interpolated,
            (unsigned long long)st.nearField, (unsigned long long)st.contradicted, (unsigned long long)st.fallbacks,
            (unsigned long long)st.unlit,
            double(st.inside) / std::max<double>(1, double(FiltersEvaluated(st))),
            double(st.visited) / std::max<double>(1, double(FiltersEvaluated(st))),
            100.0 * double(st.inside) / std::max<double>(1, double(st.visited)),
            st.seconds * 1e9 / std::max<double>(1, double(st.visited)) * double(tbb::info::default_concurrency()),
            double(st.read) / std::max<double>(1, double(FiltersEvaluated(st))),
            tLoad, st.seconds, tWrite);
    fprintf(stderr,
            "reconstruct: %.3g indexed rays per pixel; bandlimit %.4g; max radius %.4g px; min samples %llu; "
            "max candidates %llu; depth layers %d; slabs %s; lattice %d, tolerance %.4g\n",
            st.raysPerPixel, st.params.shape.bandlimit, st.params.shape.maxRadiusPixels,
            (unsigned long long)st.params.gather.minSamples, (unsigned long long)st.params.gather.maxCandidates,
            st.params.layers.maxLayers, st.params.layers.slabs > 0 ? "on" : "off", st.params.lattice.levels,
            st.params.lattice.tolerance);
    if (st.tables > 0)
        fprintf(stderr, "reconstruct: %llu filters from %llu plane tables\n",
                (unsigned long long)st.tableFilters, (unsigned long long)st.tables);
    fprintf(stderr,
            "reconstruct: gather index: %ux%u light cells, %ux%u cells of lateral position at depth %.4g "
            "(sized for %llu filters)\n",
            st.grid.lightN[0], st.grid.lightN[1], st.grid.pN[0], st.grid.pN[1], st.grid.dRef,
            (unsigned long long)st.gridHints);
    if (st.detect.probes > 0)
        fprintf(stderr,
                "reconstruct: failure detection: %llu probes, %llu disagree with the filter; %llu suspect "
                "pixels, %llu of them use their own rays\n",
                (unsigned long long)st.detect.probes, (unsigned long long)st.detect.flagged, (unsigned long long)st.detect.suspect,
                (unsigned long long)st.detect.routed);
}

}  // namespace

int main(int argc, char **argv) {
    Options o;
    if (int status = ParseOptions(argc, argv, &o); status >= 0) return status;
    std::unique_ptr<tbb::global_control> threadLimit;
    if (o.threads > 0)
        threadLimit =
            std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, size_t(o.threads));
    try {
        auto t0 = std::chrono::steady_clock::now();
        std::unique_ptr<RayDatabase> db = RayDatabase::Load(o.dbPath);
        Receivers rc = ReadReceivers(o.rcPath);
        CheckCompatible(*db, rc, DisplayName(o.dbPath, false), o.rcPath, o.pairChecks);
        double tLoad = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        ReconstructStats st;
        ReconstructOutput r = Reconstruct(*db, rc, o.params, o.detect, &st);
        auto t1 = std::chrono::steady_clock::now();
        WriteOutput(o, *db, rc, st, std::move(r));
        double tWrite = std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
        if (!o.quiet) PrintStatistics(st, tLoad, tWrite);
    } catch (const std::exception &e) {
        fprintf(stderr, "reconstruct: %s\n", e.what());
        return 1;
    }
    return 0;
}
