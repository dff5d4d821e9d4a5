#include "filtershape.h"

#include <algorithm>
#include <cmath>

namespace slf {

void FilterFootprints(const double footprint[2], double out[2]) {
    const double larger = std::max(footprint[0], footprint[1]);
    for (int k = 0; k < 2; ++k) out[k] = std::max(footprint[k], kMinFootprintRatio * larger);
}

double CapHalfWidth(double maxRadiusPixels, const double footprint[2], int k) {
    double fp[2];
    FilterFootprints(footprint, fp);
    return maxRadiusPixels * fp[k];
}

FilterShape ComputeFilterShape(double d1, const double receiverFootprint[2], double d2min, double d2max,
                               const Light &light, const ShapeParams &params) {
    FilterShape f;
    double footprint[2];
    FilterFootprints(receiverFootprint, footprint);
    if (!(d1 > d2max)) return f;  // near field: Monte Carlo only
    const double maxRadius = params.maxRadiusPixels > 0 ? params.maxRadiusPixels : AutoMaxRadius(1);
    f.useFilter = true;
    f.blendT = params.blend > 1 ? std::clamp((d1 - d2max) / ((params.blend - 1) * d2max), 0.0, 1.0) : 1.0;
    if (d2max <= 0) f.blendT = 1;
    // Inverse slopes of the occluder wedge: s(d2) = d2 / (d1 - d2).
    const double sMin = d2min / (d1 - d2min), sMax = d2max / (d1 - d2max);
    const double sAvg = 0.5 * (sMin + sMax), ds = std::max(sMax - sMin, 0.0);
    f.ownDepth = params.ownDepthSpread > 0 && d2min > 0 && ds > 0 && ds <= params.ownDepthSpread * sAvg;
    for (int k = 0; k < 2; ++k) {
        const double wy = params.bandlimit / light.Diameter(k);  // cycles per unit length
        const double fp = footprint[k];
        // eq. 9: primalScale = 2 Wpix / (Wy ds), Wpix = 0.5 / footprint.
        const double widthSheared = ds > 0 ? 1.0 / (wy * ds) : INFINITY;  // primalScale * footprint
        const double ps = widthSheared / fp;
        f.primalScale[k] = std::isfinite(ps) ? std::min(ps, 1e30) : 1e30;
        if (ps < 1) {
            // Narrower than the pixel: the simple (unsheared) pixel filter.
            f.sheared[k] = false;
            f.halfWidth[k] = 0.5 * fp;
            f.shear[k] = 0;
        } else {
            f.sheared[k] = true;
            f.halfWidth[k] = std::min(0.5 * widthSheared, maxRadius * fp);  // CapHalfWidth: fp is floored
            f.shear[k] = sAvg;  // eq. 10: primalShear = -s_avg (sign: y' = y + s dx)
            // Both y and y' = y + s dx lie on the light, so |dx| <= 2 a / s:
            // beyond that no sample can have weight (lossless for the mean
            // shear; with own depths a blocked sample of a smaller s could
            // still reach the light a little beyond: the box stays the box).
            if (sAvg > 0) f.halfWidth[k] = std::min(f.halfWidth[k], 2 * light.halfExtent[k] / sAvg);
            f.shearLo[k] = f.ownDepth ? sMin : sAvg;
            f.shearHi[k] = f.ownDepth ? sMax : sAvg;
        }
    }
    if (!f.sheared[0] && !f.sheared[1]) f.ownDepth = false;
    return f;
}

double AutoBandlimit(double raysPerPixel) {
    return std::clamp(kAutoBandlimitAtOneRay * std::cbrt(std::max(raysPerPixel, 0.0)), 1.0, 64.0);
}

double AutoMaxRadius(double raysPerPixel) {
    return std::clamp(kAutoMaxRadiusAtOneRay * std::pow(std::max(raysPerPixel, 1e-3), -1.0 / 6), 2.0, 48.0);
}

std::vector<DepthLayer> SplitDepthLayers(double d1, const std::vector<DepthBoundsMap::Interval> &intervals,
                                         int maxLayers, double minGap, double slabSlopes, double minGapSlopes) {
    std::vector<DepthLayer> layers;
    if (intervals.empty()) return layers;
    auto s = [d1](double d2) { return d2 / (d1 - d2); };
    auto depthOf = [d1](double sv) { return sv * d1 / (1 + sv); };  // inverse of s
    const double range = s(intervals.back().hi) - s(intervals.front().lo);
    // The gaps wide enough, widest first, up to maxLayers - 1 of them.
    std::vector<std::pair<double, size_t>> gaps;  // (width, index of the interval after it)
    for (size_t i = 1; i < intervals.size(); ++i) {
        const double g = s(intervals[i].lo) - s(intervals[i - 1].hi);
        if (g >= minGap * range && g >= minGapSlopes && g > 0) gaps.push_back({g, i});
    }
    std::sort(gaps.begin(), gaps.end(), [](auto &a, auto &b) { return a.first > b.first; });
    if (int(gaps.size()) > maxLayers - 1) gaps.resize(size_t(std::max(maxLayers - 1, 0)));
    std::vector<size_t> cuts;
    for (auto &g : gaps) cuts.push_back(g.second);
    std::sort(cuts.begin(), cuts.end());
    size_t first = 0;
    cuts.push_back(intervals.size());
    for (size_t cut : cuts) {
        layers.push_back({intervals[first].lo, intervals[cut - 1].hi});
        first = cut;
    }
    // Slabs: a layer still wider in s than slabSlopes is cut into equal
    // slabs of s, the widest layer's slabs first, while the count allows.
    if (!(slabSlopes > 0) || int(layers.size()) >= maxLayers) return layers;
    std::vector<int> pieces(layers.size(), 1);
    auto slabWidth = [&](size_t l) { return (s(layers[l].hi) - s(layers[l].lo)) / pieces[l]; };
    for (int total = int(layers.size()); total < maxLayers; ++total) {
        size_t widest = 0;
        for (size_t l = 1; l < layers.size(); ++l)
            if (slabWidth(l) > slabWidth(widest)) widest = l;
        if (!(slabWidth(widest) > slabSlopes)) break;
        ++pieces[widest];
    }
    std::vector<DepthLayer> slabs;
    for (size_t l = 0; l < layers.size(); ++l) {
        const double s0 = s(layers[l].lo), s1 = s(layers[l].hi);
        for (int k = 0; k < pieces[l]; ++k) {
            const double lo = k == 0 ? layers[l].lo : depthOf(s0 + (s1 - s0) * k / pieces[l]);
            const double hi = k == pieces[l] - 1 ? layers[l].hi : depthOf(s0 + (s1 - s0) * (k + 1) / pieces[l]);
            slabs.push_back({lo, hi});
        }
    }
    return slabs;
}

bool FilterContradictsOwnRays(double Vf, double filterSamples, double Vown, double ownRays) {
    if (!(filterSamples > 0 && ownRays > 0)) return false;
    const double n = filterSamples + ownRays;
    const double p = (Vf * filterSamples + Vown * ownRays) / n;
    const double variance = p * (1 - p) * (1 / filterSamples + 1 / ownRays);
    const double d = std::fabs(Vf - Vown);
    // p (1 - p) = 0 only where both are 0 or both 1: they agree.
    return variance > 0 ? d > kContradictionZ * std::sqrt(variance) : false;
}

double ErrorWeightedShare(double Vf, double filterSamples, double Vown, double ownRays) {
    if (!(filterSamples > 0 && ownRays > 0)) return 1;
    const double p = (Vf * filterSamples + Vown * ownRays) / (filterSamples + ownRays);
    const double varOwn = p * (1 - p) / ownRays, varFilter = p * (1 - p) / filterSamples;
    // The squared difference's excess over kBiasSignificance times its
    // variance: beyond 2 standard deviations of the difference (a filter
    // of many samples, unbiased, would otherwise lose weight to the own
    // rays' noise whenever they stray: simulated with binomial estimates,
    // 5000 filter samples against 64 own rays, the blend's squared error
    // grew by a median 3.3 times with the plain excess over one variance,
    // 1.6 over four, 1.07 over nine; the scenes' blended pixels in
    // ErrorWeightedShare's comment).
    const double bias2 =
        std::max(0.0, (Vf - Vown) * (Vf - Vown) - kBiasSignificance * (varOwn + varFilter));
    const double total = varOwn + varFilter + bias2;
    // total = 0 only where both are 0 or both 1: they agree, any weight.
    return total > 0 ? varOwn / total : 1;
}

double BlendWeight(double t, double filterSamples, double ownRays) {
    // Measured (512x512, defaults): a lit pixel blended at t = 0.033 from a
    // 6-sample filter gave 0.978; with this, near-field and blended pixels'
    // RMSE falls 1-7% on grids, trees, complex and foliage. Weighing a
    // filter up by its count made grids at 1 spp worse (0.0100 -> 0.0131).
    const double nf = t * filterSamples, nm = (1 - t) * ownRays;
    return nf + nm > 0 ? std::min(t, nf / (nf + nm)) : t;
}

int AutoDepthLayers(double raysPerPixel) {
    const double n = std::max(raysPerPixel, 1.0);
    return int(std::clamp(std::lround(2 + std::log2(n)), 3l, 5l));
}

}  // namespace slf
