#include "axisaligned.h"

#include "surface.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>

#include "nearfield.h"
#include "pixelplan.h"

namespace slf {

double AutoAxisAlignedMu(double raysPerPixel) { return std::max(1.0, std::pow(raysPerPixel / 16.0, 1.0 / 6.0)); }

double AxisAlignedBeta(double d1, double d2max, double fp, double sigma, double mu) {
    const double s2 = d1 / d2max - 1;
    return std::max(sigma * s2, (d1 / d2max) * fp) / (3 * mu);
}

double AxisAlignedRays(double d1, double d2min, double d2max, const double fp[2], const double sigma[2], double mu) {
    const double s1 = d1 / d2min - 1, s2 = d1 / d2max - 1;
    const double ap = fp[0] * fp[1], al = 4 * sigma[0] * sigma[1];
    const double a = 1 + mu * s1 / s2, b = mu * (2 / s2) * std::sqrt(ap / al) + 1 / (1 + s2);
    return 4 * a * a * b * b;
}

void LightDeviation(const Light &light, double sigma[2]) {
    // Midpoint rule over the light's bounding box: the profile is 0 outside.
    constexpr int kN = 128;
    double m0 = 0, m2[2] = {0, 0};
    for (int i = 0; i < kN; ++i)
        for (int j = 0; j < kN; ++j) {
            const double y1 = light.halfExtent[0] * ((i + 0.5) / kN * 2 - 1);
            const double y2 = light.halfExtent[light.shape == LightShape::Disc ? 0 : 1] * ((j + 0.5) / kN * 2 - 1);
            const double w = light.Profile(y1, y2);
            m0 += w;
            m2[0] += w * y1 * y1;
            m2[1] += w * y2 * y2;
        }
    for (int k = 0; k < 2; ++k) sigma[k] = m0 > 0 ? std::sqrt(m2[k] / m0) : 0;
}

namespace {

// What the filter reads of one pixel.
struct AaPixel {
    double x[2] = {0, 0};  // lateral position in the light frame
    double d = 0;          // depth
    Vec3 p, n;
    double beta[2] = {0, 0};  // Gaussian deviation per light axis; 0: no filter
    int radius = 0;           // taps each side, in pixels
    float V = 0;              // own estimate (or exact: lit, unlit)
    bool source = false;      // its own estimate may be averaged into neighbours'
};

bool SameSurface(const AaPixel &a, const AaPixel &b) { return SameSurface(a.p, a.n, b.p, b.n); }

// The Gaussian of the centre pixel at the other's position: lateral
// distance in the light frame (the analysis's x), and the depth difference
// as a lateral one, so receivers on a surface that contains the light's
// normal (same lateral position, different depths) are not taken as one.
double GaussianWeight(const AaPixel &centre, const AaPixel &other) {
    double e = 0;
    for (int k = 0; k < 2; ++k) {
        const double t = (other.x[k] - centre.x[k]) / centre.beta[k];
        e += t * t;
    }
    const double t = (other.d - centre.d) / std::min(centre.beta[0], centre.beta[1]);
    return std::exp(-0.5 * (e + t * t));
}

}  // namespace

AxisAlignedOutput ReconstructAxisAligned(const PixelContext &ctx, const AxisAlignedParams &params,
                                         std::vector<float> *V, std::vector<float> *d2minOut,
                                         std::vector<float> *d2maxOut, std::vector<float> *ownOut,
                                         std::vector<float> *raysWanted, std::vector<float> *betaPixels) {
    const Receivers &rc = ctx.rc;
    const Light &L = ctx.db.Header().light;
    const uint32_t W = rc.width, H = rc.height;
    AxisAlignedOutput result;
    const double mu = params.mu > 0 ? params.mu : AutoAxisAlignedMu(ctx.raysPerPixel);
    result.mu = mu;
    double sigma[2];
    LightDeviation(L, sigma);
    std::vector<AaPixel> px(size_t(W) * H);
    std::vector<double> wantedSum(H, 0);
    std::vector<uint64_t> wantedCount(H, 0), filteredCount(H, 0);
    // Per pixel: the own estimate, the bounds (the same as the sheared
    // filter's, pixelplan.h) and the Gaussian.
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &rows) {
        for (uint32_t y = rows.begin(); y < rows.end(); ++y)
            for (uint32_t x = 0; x < W; ++x) {
                const size_t i = size_t(y) * W + x;
                if (!rc.Hit(i)) continue;
                AaPixel &a = px[i];
                a.p = rc.Position(i);
                a.n = rc.Normal(i);
                a.x[0] = L.Lateral(a.p, 0);
                a.x[1] = L.Lateral(a.p, 1);
                a.d = L.Depth(a.p);
                double weighted = 0, total = 0;
                uint32_t count = 0;
                OwnEstimate(ctx.db, L, uint32_t(i), &weighted, &total, &count);
                (*ownOut)[i] = float(count);
                const PixelPlan plan = PlanPixel(ctx, x, y);
                (*raysWanted)[i] = float(count);
                if (plan.r.kind == PixelKind::Unlit) {
                    a.V = 0;
                    continue;
                }
                a.source = total > 0;
                if (a.source) a.V = float(weighted / total);
                if (plan.done) {
                    // No occluder in the frustum: exactly lit (or, where the
                    // pixel's own rays met one the shared rays missed, their
                    // estimate).
                    a.V = float(plan.r.V);
                    continue;
                }
                const double d1 = plan.q.d1, lo = plan.q.d2min, hi = plan.q.d2max;
                (*d2minOut)[i] = float(lo);
                (*d2maxOut)[i] = float(hi);
                const double fp[2] = {plan.footprint[0], plan.footprint[1]};
                if (hi > 0 && lo > 0 && d1 > hi) {
                    const double n = std::min(params.maxRays, AxisAlignedRays(d1, lo, hi, fp, sigma, mu));
                    (*raysWanted)[i] = float(std::max(double(count), std::ceil(n)));
                    wantedSum[y] += (*raysWanted)[i];
                    ++wantedCount[y];
                    double reach = 0;
                    for (int k = 0; k < 2; ++k) {
                        a.beta[k] = std::min(AxisAlignedBeta(d1, hi, fp[k], sigma[k], mu),
                                             params.maxRadiusPixels * fp[k] / 3);
                        reach = std::max(reach, 3 * a.beta[k] / fp[k]);
                    }
                    a.radius = int(std::floor(std::min(reach, params.maxRadiusPixels)));
                    (*betaPixels)[i] = float(a.beta[0] / fp[0]);
                } else {
                    // Near field (d1 <= d2max): the own estimate.
                    wantedSum[y] += count;
                    ++wantedCount[y];
                }
                if (!a.source) {
                    // No ray of its own (fractional spp): its neighbours'
                    // (lit if no ray reached its neighbourhood at all, as the
                    // sheared filter's near field).
                    double Vn = 1;
                    uint32_t own = 0;
                    bool borrowed = false;
                    NearFieldEstimate(ctx.db, x, y, &Vn, &own, &borrowed);
                    a.V = float(Vn);
                    if (a.radius == 0) a.radius = 1, a.beta[0] = fp[0], a.beta[1] = fp[1];
                }
                if (a.radius > 0) ++filteredCount[y];
            }
    });
    // Each pixel's estimate weighs the same whatever its rays (Mehta et
    // al.); weighing by rays measured worse on grids at 512x512 with
    // adaptive rays (RMSE 0.0125 against 0.0121): it lets the many-ray
    // pixels of the near field and the penumbrae spread their value.
    // Separable passes (as Mehta et al.): along rows, then along columns,
    // each with the centre pixel's Gaussian; weights renormalised over the
    // taps on the same surface with an estimate of their own.
    std::vector<double> rowSum(size_t(W) * H, 0), rowWeight(size_t(W) * H, 0);
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &rows) {
        for (uint32_t y = rows.begin(); y < rows.end(); ++y)
            for (uint32_t x = 0; x < W; ++x) {
                const size_t i = size_t(y) * W + x;
                const AaPixel &a = px[i];
                if (a.source) {
                    rowSum[i] = a.V;
                    rowWeight[i] = 1;
                }
                if (a.radius == 0) continue;
                const uint32_t x0 = uint32_t(std::max<int64_t>(0, int64_t(x) - a.radius));
                const uint32_t x1 = uint32_t(std::min<int64_t>(W - 1, int64_t(x) + a.radius));
                for (uint32_t xx = x0; xx <= x1; ++xx) {
                    const AaPixel &b = px[size_t(y) * W + xx];
                    if (xx == x || !b.source || !rc.Hit(size_t(y) * W + xx) || !SameSurface(a, b)) continue;
                    const double w = GaussianWeight(a, b);
                    rowSum[i] += w * b.V;
                    rowWeight[i] += w;
                }
            }
    });
    tbb::parallel_for(tbb::blocked_range<uint32_t>(0, H), [&](const tbb::blocked_range<uint32_t> &rows) {
        for (uint32_t y = rows.begin(); y < rows.end(); ++y)
            for (uint32_t x = 0; x < W; ++x) {
                const size_t i = size_t(y) * W + x;
                const AaPixel &a = px[i];
                if (!rc.Hit(i)) continue;
                if (a.radius == 0) {
                    (*V)[i] = a.V;
                    continue;
                }
                double sum = 0, weight = 0;
                if (rowWeight[i] > 0) sum = rowSum[i], weight = rowWeight[i];
                const uint32_t y0 = uint32_t(std::max<int64_t>(0, int64_t(y) - a.radius));
                const uint32_t y1 = uint32_t(std::min<int64_t>(H - 1, int64_t(y) + a.radius));
                for (uint32_t yy = y0; yy <= y1; ++yy) {
                    const size_t j = size_t(yy) * W + x;
                    if (yy == y || !(rowWeight[j] > 0) || !rc.Hit(j) || !SameSurface(a, px[j])) continue;
                    const double w = GaussianWeight(a, px[j]);
                    sum += w * rowSum[j];
                    weight += w * rowWeight[j];
                }
                (*V)[i] = weight > 0 ? float(std::clamp(sum / weight, 0.0, 1.0)) : a.V;
            }
    });
    double ws = 0;
    uint64_t wc = 0;
    for (uint32_t y = 0; y < H; ++y) {
        ws += wantedSum[y];
        wc += wantedCount[y];
        result.filtered += filteredCount[y];
    }
    result.meanRaysWanted = wc > 0 ? ws / double(wc) : 0;
    return result;
}

}  // namespace slf
