// sample: stage 1. Finds each pixel's receiver and traces sparse shadow rays
// (or a Monte Carlo estimate) for a scene; see `sample --help`.
#include "cli.h"
#include <tbb/global_control.h>

#include <chrono>
#include <cmath>
#include <memory>

#include "exr.h"
#include "samples.h"
#include "scene.h"
#include "tracer.h"

using namespace slf;

namespace {
bool ParseResolution(const std::string &s, uint32_t *w, uint32_t *h) {
    uint32_t a, b;
    if (!ParseSize(s, kMaxImageSide, &a, &b) || uint64_t(a) * b > kMaxPixels) return false;
    *w = a;
    *h = b;
    return true;
}

double Seconds(std::chrono::steady_clock::time_point since) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}
}  // namespace

// One channel of a reconstruct output for the image being sampled: the
// file must be that size and hold the channel (expected: what it should be).
static const std::vector<float> &ReconstructChannel(const FloatImage &img, const std::string &name,
                                                    const char *channel, const char *expected, uint32_t width,
                                                    uint32_t height) {
    if (img.width != width || img.height != height)
        Fail("%s is %ux%u but the image being sampled is %ux%u", name.c_str(), img.width, img.height, width, height);
    auto it = img.channels.find(channel);
    if (it == img.channels.end()) Fail("%s: no channel %s (expected %s)", name.c_str(), channel, expected);
    return it->second;
}

// The suspect pixels of a reconstruct output (channel diag.suspect).
static std::vector<uint8_t> ReadSuspectMask(const std::string &path, uint32_t width, uint32_t height) {
    const FloatImage img = ReadExr(path);
    const std::vector<float> &suspect = ReconstructChannel(img, DisplayName(path, false), "diag.suspect",
                                                           "a reconstruct output of a run with probes", width, height);
    std::vector<uint8_t> mask(suspect.size());
    for (size_t i = 0; i < mask.size(); ++i) mask[i] = suspect[i] > 0.5f;
    return mask;
}

// A reconstruct --filter axis-aligned output's diag.raysWanted: the rays
// per pixel each pixel is to have. The file's light must be the scene's
// (the rays it asks for follow from its bounds), and its total is held to
// what --spp 4096 would trace.
static std::vector<uint32_t> ReadRaysWanted(const std::string &path, uint32_t width, uint32_t height,
                                            const Light &light) {
    Light fileLight;
    bool hasLight = false;
    const FloatImage img = ReadExr(path, &fileLight, &hasLight);
    const std::string name = DisplayName(path, false);
    const std::vector<float> &wanted = ReconstructChannel(img, name, "diag.raysWanted",
                                                          "a reconstruct --filter axis-aligned output", width, height);
    if (!hasLight) Fail("%s: no slf.light attributes (expected a reconstruct output of this scene)", name.c_str());
    if (!SameLight(fileLight, light))
        Fail("%s is for another light than the scene's (expected a reconstruct output of this scene):\n"
             "  file:  %s\n  scene: %s", name.c_str(), Describe(fileLight).c_str(), Describe(light).c_str());
    std::vector<uint32_t> rays(wanted.size());
    uint64_t total = 0;
    for (size_t i = 0; i < rays.size(); ++i) {
        const float v = wanted[i];
        if (!(v >= 0 && v <= 65536))
            Fail("%s: diag.raysWanted of pixel (%zu, %zu) is %g, not within [0, 65536]", name.c_str(), i % width,
                 i / width, double(v));
        rays[i] = uint32_t(std::ceil(v));
        total += rays[i];
    }
    if (total > 4096ull * rays.size())
        Fail("%s asks for %llu rays in all, more than 4096 per pixel", name.c_str(), (unsigned long long)total);
    return rays;
}

int main(int argc, char **argv) {
    CLI::App app{"usage: sample SCENE.toml --receivers R.exr (--spp X --samples S.bin | --mc N -o V.exr) [options]\n\n"
        
        "sample: stage 1 of the shadow light field pipeline (Egan et al. 2011).\n"
        "Traces one camera ray per pixel centre to find the receivers (written as an\n"
        "OpenEXR G-buffer, formats/RECEIVERS.md), then either sparse shadow rays\n"
        "(--spp, written as a sample file, formats/SAMPLES.md) or a stratified Monte\n"
        "Carlo estimate of the visible light fraction V (--mc, written as OpenEXR).",
        "sample"};
    std::string scenePath, receiversPath, samplesPath, outPath, resolution, refinePath, raysFromPath;
    double spp = -1, nearFactor = 1.1;
    int64_t mc = -1, nearSpp = -1, seed = 1, threads = 0, probeSpacing = 0, probeSpp = 64, evidenceSpp = 16;
    bool quiet = false;
    app.add_option("scene", scenePath, "Scene description (TOML, scenes/README.md)")->required();
    app.add_option("--resolution", resolution, "Image size WxH, overriding the scene's camera resolution");
    app.add_option("--receivers", receiversPath, "Output: receivers G-buffer (OpenEXR)")->required();
    app.add_option("--spp", spp, "Sparse shadow rays per pixel; fractions allowed (0.25 = one pixel in four)");
    app.add_option("--samples", samplesPath, "Output with --spp: sample file, '-' for stdout");
    app.add_option("--near-spp", nearSpp,
                   "Rays of its own (after its shared rays) per near-field pixel (receiver depth\n"
                   "below --near-factor times the deepest occluder hit in its light frustum):\n"
                   "reconstruct uses their own Monte Carlo estimate there. Default: 64 spp^(3/4)\n"
                   "(at least 64: 64, 181, 512 at 1, 4, 16 spp), so that their error falls with\n"
                   "--spp as the filtered pixels' does and stays near theirs");
    app.add_option("--evidence-spp", evidenceSpp,
                   "Rays of its own per receiver declared lit without evidence: no hit of the\n"
                   "shared rays in its light frustum, while a neighbouring pixel's ray was\n"
                   "blocked or a neighbouring pixel is no receiver (the sky beside a silhouette):\n"
                   "a small occluder the shared rays may have missed. If one of them\n"
                   "is blocked, the pixel gets --near-spp rays of its own (the same sequence\n"
                   "continued) and reconstruct uses their Monte Carlo estimate. 0: none")
        ->capture_default_str();
    app.add_option("--near-factor", nearFactor,
                   "Near-field limit as a multiple of the deepest occluder depth d2max in\n"
                   "the receiver's frustum; keep it >= reconstruct's --blend")
        ->capture_default_str();
    app.add_option("--probe-spacing", probeSpacing,
                   "Failure detection: every Nth pixel along x and y is a probe with --probe-spp\n"
                   "rays of its own; reconstruct flags the filter where probes disagree with it\n"
                   "(diag.suspect). 0: no probes")
        ->capture_default_str();
    app.add_option("--probe-spp", probeSpp, "Rays of its own per probe pixel")->capture_default_str();
    app.add_option("--refine", refinePath,
                   "A reconstruct output: its suspect pixels (diag.suspect = 1) get --near-spp rays\n"
                   "of their own, which reconstruct then uses instead of the filter. Same scene,\n"
                   "--spp, --seed and probes as the run that reconstruct read");
    app.add_option("--rays-from", raysFromPath,
                   "A reconstruct --filter axis-aligned output: each pixel gets diag.raysWanted rays\n"
                   "in all, its shared rays included (the adaptive count of Mehta et al. 2012 from\n"
                   "that run's bounds), the rest from its own sequence. Same scene and --seed as\n"
                   "the run that reconstruct read, so its rays are the first of these");
    std::string ownRays = "auto";
    app.add_option("--own-rays", ownRays,
                   "How the pixels' own rays (near-field, evidence, probe, refined, adaptive) are\n"
                   "written: 'tally' counts them per pixel (rays, visible rays, light weights;\n"
                   "formats/SAMPLES.md 2.6), traced as occlusion rays; 'records' writes each as a\n"
                   "record with its nearest hit; 'auto' tallies unless builddb's default (the median\n"
                   "ray count) would index some of them: more than half of the pixels with own rays,\n"
                   "or a fractional --spp")
        ->capture_default_str();
    app.add_option("--mc", mc, "Instead of sparse rays: Monte Carlo with N stratified rays per pixel");
    app.add_option("-o,--output", outPath, "Output with --mc: V and shaded RGB (OpenEXR), '-' for stdout");
    app.add_option("--seed", seed, "Seed of the light-position sequence")->capture_default_str();
    app.add_option("--threads", threads, "Worker threads (0 = all cores)")->capture_default_str();
    app.add_flag("-q,--quiet", quiet, "No statistics on stderr");
    if (int status = ParseCommandLine(app, argc, argv); status >= 0) return status;
    auto usage = [&](const std::string &message) { return UsageError(app, message); };
    const bool sparse = spp >= 0, monteCarlo = mc >= 0;
    if (sparse == monteCarlo) return usage("give exactly one of --spp (sparse samples) and --mc (Monte Carlo)");
    if (sparse && samplesPath.empty()) return usage("--spp needs --samples FILE (or '-' for stdout)");
    if (sparse && !outPath.empty()) return usage("-o is for --mc; sparse samples go to --samples");
    if (monteCarlo && outPath.empty()) return usage("--mc needs -o FILE");
    if (monteCarlo && !samplesPath.empty()) return usage("--samples is for --spp, not --mc");
    if (sparse && !(spp > 0 && spp <= 4096 && std::isfinite(spp))) return usage("--spp must be within (0, 4096]");
    if (monteCarlo && (mc < 1 || mc > (1 << 20))) return usage("--mc must be within [1, 1048576]");
    if (nearSpp < -1 || nearSpp > 65536) return usage("--near-spp must be within [0, 65536]");
    if (evidenceSpp < 0 || evidenceSpp > 65536) return usage("--evidence-spp must be within [0, 65536]");
    // Near-field pixels are Monte Carlo: 64 spp^(3/4) rays keep their error
    // about the filtered pixels' at 4 and 16 spp (measured on grids and
    // complex; README "Convergence", seventh session).
    if (sparse && nearSpp < 0) nearSpp = std::max<int64_t>(64, std::llround(64 * std::pow(spp, 0.75)));
    if (!(nearFactor >= 1 && nearFactor < 100)) return usage("--near-factor must be within [1, 100)");
    if (seed < 0 || seed > 0xffffffffLL) return usage("--seed must be within [0, 2^32)");
    if (probeSpacing < 0 || probeSpacing > 65536) return usage("--probe-spacing must be within [0, 65536]");
    if (probeSpp < 1 || probeSpp > 65536) return usage("--probe-spp must be within [1, 65536]");
    if (monteCarlo && (probeSpacing > 0 || !refinePath.empty() || !raysFromPath.empty()))
        return usage("--probe-spacing, --refine and --rays-from are for --spp, not --mc");
    if (threads < 0 || threads > 4096) return usage("--threads must be within [0, 4096]");
    if (ownRays != "auto" && ownRays != "tally" && ownRays != "records")
        return usage("--own-rays must be auto, tally or records");
    if (monteCarlo && ownRays != "auto") return usage("--own-rays is for --spp, not --mc");
    if (receiversPath == "-") return usage("--receivers must be a file (stdout is kept for the samples)");
    if (!samplesPath.empty() && samplesPath != "-" && samplesPath == receiversPath)
        return usage("--samples and --receivers name the same file");

    std::unique_ptr<tbb::global_control> threadLimit;
    if (threads > 0)
        threadLimit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, size_t(threads));
    try {
        auto t0 = std::chrono::steady_clock::now();
        Scene scene = LoadScene(scenePath);
        // Open every output before any work, and commit them together at the
        // end, so a bad path or a failure never leaves one without the other.
        OutputFile receiversOut(receiversPath);
        OutputFile dataOut(sparse ? samplesPath : outPath);
        if (!resolution.empty() && !ParseResolution(resolution, &scene.camera.width, &scene.camera.height))
            return usage(StringPrintf("--resolution must be WxH with 1 <= W, H and W * H <= %llu",
                                      (unsigned long long)kMaxPixels));
        // Shadow rays to expect: --mc's, or --spp's with the near field's
        // and other own rays (at 1 spp 3.6-12 per pixel on the scenes).
        const double expectedRays =
            double(scene.camera.width) * scene.camera.height * (monteCarlo ? double(mc) : 8 * spp);
        const Tracer::BvhQuality quality = BvhQualityFor(expectedRays, scene.TriangleCount());
        Tracer tracer(scene, quality);
        double tLoad = Seconds(t0);
        auto t1 = std::chrono::steady_clock::now();
        const TracedReceivers traced = tracer.TraceReceivers(scene.camera, scene.light);
        const Receivers &rc = traced.gbuffer;
        size_t hits = 0;
        for (float a : rc.mask) hits += a > 0;
        double tPrimary = Seconds(t1);
        SampleStats stats;
        if (sparse) {
            SparseOptions opt;
            opt.spp = spp;
            opt.nearSpp = uint32_t(nearSpp);
            opt.nearFactor = nearFactor;
            opt.evidenceSpp = uint32_t(evidenceSpp);
            opt.seed = uint32_t(seed);
            opt.probeSpacing = uint32_t(probeSpacing);
            opt.probeSpp = uint32_t(probeSpp);
            if (!refinePath.empty()) opt.refine = ReadSuspectMask(refinePath, rc.width, rc.height);
            if (!raysFromPath.empty()) opt.raysWanted = ReadRaysWanted(raysFromPath, rc.width, rc.height, scene.light);
            opt.ownRays = ownRays == "tally"     ? SparseOptions::OwnRays::Tally
                          : ownRays == "records" ? SparseOptions::OwnRays::Records
                                                 : SparseOptions::OwnRays::Auto;
            std::vector<OwnTally> tallies;
            const std::vector<std::vector<SampleRecord>> rows = TraceSparseSamples(tracer, traced, opt, &stats, &tallies);
            SampleFileHeader header;
            header.width = rc.width;
            header.height = rc.height;
            header.light = scene.light;
            WriteSampleFile(dataOut, header, rows, tallies);
        } else {
            std::vector<float> V = TraceMonteCarlo(tracer, traced, uint32_t(mc), uint32_t(seed), &stats);
            FloatImage img;
            img.width = rc.width;
            img.height = rc.height;
            img.stringAttributes["slf.method"] = StringPrintf("stratified Monte Carlo, %lld rays per pixel", (long long)mc);
            std::vector<float> R(V.size(), 0), G(V.size(), 0), B(V.size(), 0);
            const IrradianceQuadrature irradiance(scene.light);
            for (size_t i = 0; i < V.size(); ++i) {
                if (!rc.Hit(i)) continue;
                double e0 = irradiance.Irradiance(traced.position[i], rc.Normal(i)) / M_PI;
                R[i] = float(rc.albedo[0][i] * e0 * V[i]);
                G[i] = float(rc.albedo[1][i] * e0 * V[i]);
                B[i] = float(rc.albedo[2][i] * e0 * V[i]);
            }
            img.channels["V"] = V;
            img.channels["R"] = R;
            img.channels["G"] = G;
            img.channels["B"] = B;
            img.channels["A"] = rc.mask;
            WriteExr(dataOut, img, &scene.light);
        }
        WriteReceivers(receiversOut, rc);
        receiversOut.Commit();
        dataOut.Commit();
        if (!quiet) {
            fprintf(stderr,
                    "sample: %s: %zu triangles, %ux%u, %zu receivers; load+BVH %.3f s (%s quality), camera rays "
                    "%.3f s\n",
                    scenePath.c_str(), scene.TriangleCount(), rc.width, rc.height, hits, tLoad,
                    quality == Tracer::BvhQuality::High ? "high" : "medium", tPrimary);
            fprintf(stderr, "sample: %llu shadow rays in %.3f s (%.2f Mrays/s)", (unsigned long long)stats.shadowRays,
                    stats.seconds, stats.shadowRays / std::max(stats.seconds, 1e-9) / 1e6);
            if (sparse)
                fprintf(stderr,
                        ", of which %llu own rays (%s) for %llu near-field, %llu probe, %llu refined, %llu adaptive "
                        "and %llu lit-without-evidence pixels (%llu of them found blocked)",
                        (unsigned long long)stats.extraRays, stats.tallied ? "tallied" : "records",
                        (unsigned long long)stats.nearFieldPixels,
                        (unsigned long long)stats.probePixels, (unsigned long long)stats.refinedPixels,
                        (unsigned long long)stats.adaptivePixels, (unsigned long long)stats.evidencePixels, (unsigned long long)stats.evidenceBlocked);
            if (sparse)
                fprintf(stderr, "; shared rays %.3f s, bounds map %.3f s, near-field decision %.3f s, own rays %.3f s",
                        stats.sharedSeconds, stats.mapSeconds, stats.nearSeconds, stats.ownSeconds);
            fprintf(stderr, "; total %.3f s\n", Seconds(t0));
        }
    } catch (const std::exception &e) {
        fprintf(stderr, "sample: %s\n", e.what());
        return 1;
    }
    return 0;
}
