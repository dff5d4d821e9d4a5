#include "filter.h"

#include <algorithm>
#include <array>
#include <cmath>

namespace slf {

FilterShape ComputeFilterShape(double d1, const double footprint[2], double d2min, double d2max, const Light &light,
                               const FilterParams &params) {
    FilterShape f;
    if (!(d1 > d2max)) return f;  // near field: Monte Carlo only
    f.useFilter = true;
    f.blendT = params.blend > 1 ? std::clamp((d1 - d2max) / ((params.blend - 1) * d2max), 0.0, 1.0) : 1.0;
    if (d2max <= 0) f.blendT = 1;
    // Inverse slopes of the occluder wedge: s(d2) = d2 / (d1 - d2).
    const double sMin = d2min / (d1 - d2min), sMax = d2max / (d1 - d2max);
    const double sAvg = 0.5 * (sMin + sMax), ds = std::max(sMax - sMin, 0.0);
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
            f.halfWidth[k] = std::min(0.5 * widthSheared, params.maxRadiusPixels * fp);
            f.shear[k] = sAvg;  // eq. 10: primalShear = -s_avg (sign: y' = y + s dx)
            // Both y and y' = y + s dx lie on the light, so |dx| <= 2 a / s:
            // beyond that no sample can have weight (lossless clamp).
            if (sAvg > 0) f.halfWidth[k] = std::min(f.halfWidth[k], 2 * light.halfExtent[k] / sAvg);
        }
    }
    return f;
}

namespace {
// Area of {(x, y) in disc(R) : x <= X, y <= Y}.
double DiscCornerArea(double R, double X, double Y) {
    if (X <= -R || Y <= -R) return 0;
    X = std::min(X, R);
    const double R2 = R * R;
    // Integral of sqrt(R^2 - t^2) from -R to t.
    auto H = [&](double t) {
        t = std::clamp(t, -R, R);
        return 0.5 * (t * std::sqrt(std::max(R2 - t * t, 0.0)) + R2 * std::asin(t / R)) + 0.25 * M_PI * R2;
    };
    if (Y >= R) return 2 * H(X);  // full chords up to X
    // Chord at abscissa t spans [-h(t), h(t)]; the part below Y has length
    // min(Y, h) + h where positive.
    const double c = std::sqrt(R2 - Y * Y);  // |t| > c: h(t) < |Y|
    double area = 0;
    if (Y > 0) {
        // t in [-R, -c] and [c, R]: whole chord (2h); t in [-c, c]: Y + h.
        area += 2 * (H(std::min(X, -c)) - H(-R));
        if (X > -c) area += Y * (std::min(X, c) + c) + (H(std::min(X, c)) - H(-c));
        if (X > c) area += 2 * (H(X) - H(c));
    } else {
        // Only t in [-c, c] contributes: Y + h(t) > 0 there.
        if (X > -c) area += Y * (std::min(X, c) + c) + (H(std::min(X, c)) - H(-c));
    }
    return area;
}
}  // namespace

double DiscRectangleArea(double R, double x0, double x1, double y0, double y1) {
    if (x1 <= x0 || y1 <= y0) return 0;
    double a = DiscCornerArea(R, x1, y1) - DiscCornerArea(R, x0, y1) - DiscCornerArea(R, x1, y0) +
               DiscCornerArea(R, x0, y0);
    return std::max(a, 0.0);
}

double LightCoverage(const Light &light, double y1, double y2, double h1, double h2) {
    const double tiny1 = 1e-9 * light.halfExtent[0], tiny2 = 1e-9 * light.halfExtent[1];
    if (light.shape == LightShape::Rectangle) {
        auto overlap = [](double y, double a, double h, double tiny) {
            if (h <= tiny) return std::fabs(y) <= a ? 1.0 : 0.0;
            double lo = std::max(y - a, -h), hi = std::min(y + a, h);
            return std::max(hi - lo, 0.0) / (2 * h);
        };
        return overlap(y1, light.halfExtent[0], h1, tiny1) * overlap(y2, light.halfExtent[1], h2, tiny2);
    }
    const double R = light.halfExtent[0];
    if (h1 <= tiny1 && h2 <= tiny2) return y1 * y1 + y2 * y2 <= R * R ? 1.0 : 0.0;
    // The set of shifts u with y' - u in the disc is the disc centred at y'.
    if (h1 <= tiny1 || h2 <= tiny2) {  // degenerate box: a segment
        if (h1 <= tiny1) std::swap(y1, y2), std::swap(h1, h2);
        double half2 = R * R - y2 * y2;  // chord of disc(y') at second coordinate 0
        if (half2 <= 0) return 0;
        double c = std::sqrt(half2), lo = std::max(y1 - c, -h1), hi = std::min(y1 + c, h1);
        return std::max(hi - lo, 0.0) / (2 * h1);
    }
    return DiscRectangleArea(R, -h1 - y1, h1 - y1, -h2 - y2, h2 - y2) / (4 * h1 * h2);
}

LightStrata ComputeLightStrata(const Light &L) {
    LightStrata bw{};
    constexpr int kQ = 96;
    for (int B = 1; B <= 4; ++B)
        for (int i = 0; i < kQ; ++i)
            for (int j = 0; j < kQ; ++j) {
                const double y0 = ((i + 0.5) / kQ * 2 - 1) * L.halfExtent[0], y1 = ((j + 0.5) / kQ * 2 - 1) * L.halfExtent[1];
                const int b0 = i * B / kQ, b1 = j * B / kQ;
                bw.w[B - 1][b1 * B + b0] += L.Profile(y0, y1);
            }
    return bw;
}

GatherContext::GatherContext(const RayDatabase &database)
    : db(database), strata(ComputeLightStrata(database.Header().light)) {
    const RayDbHeader &h = db.Header();
    sampleWeight.assign(h.count, 1.0f);
    const uint64_t pixels = uint64_t(h.width) * h.height;
    for (uint64_t p = 0; p < pixels; ++p) {
        uint64_t n = 0;  // the pixel's rays in the grid
        for (const uint32_t *it = db.OwnBegin(uint32_t(p)); it != db.OwnEnd(uint32_t(p)); ++it) n += *it < h.indexedCount;
        for (const uint32_t *it = db.OwnBegin(uint32_t(p)); it != db.OwnEnd(uint32_t(p)); ++it)
            sampleWeight[*it] = float(1.0 / double(std::max<uint64_t>(n, 1)));
    }
}

bool GatherFiltered(const GatherContext &ctx, const double x0[2], double d1, double ownTolerance, double d2max,
                    const FilterShape &f, const FilterParams &params, double *V, GatherStats *stats) {
    const RayDatabase &db = ctx.db;
    const float *sampleWeight = ctx.sampleWeight.data();
    const RayDbHeader &h = db.Header();
    const Light &L = h.light;
    const double *vmin[2] = {&h.v1min, &h.v2min}, *vmax[2] = {&h.v1max, &h.v2max};
    const uint32_t n[2] = {h.gridN1, h.gridN2}, m[2] = {h.lightN1, h.lightN2};
    // Per light cell [y_lo, y_hi] along each axis, the v cells of rays that
    // cross depth d1 inside the box, dx = y + v d1 - x0 in [-h, h], and whose
    // sheared light coordinate y + s dx can still lie on the light.
    uint32_t vLo[2][kRayDbMaxLightCells], vHi[2][kRayDbMaxLightCells];
    bool vAny[2][kRayDbMaxLightCells];
    for (int k = 0; k < 2; ++k) {
        const double cell = 2 * L.halfExtent[k] / m[k];
        for (uint32_t l = 0; l < m[k]; ++l) {
            vAny[k][l] = false;
            // Slack for records at the light's edge (stored within 1e-5).
            const double ylo = -L.halfExtent[k] * (1 + 1e-5) + l * cell, yhi = ylo + cell + 2e-5 * L.halfExtent[k];
            double dxLo = -f.halfWidth[k], dxHi = f.halfWidth[k];
            if (f.shear[k] > 0) {
                dxLo = std::max(dxLo, (-L.halfExtent[k] - yhi) / f.shear[k]);
                dxHi = std::min(dxHi, (L.halfExtent[k] - ylo) / f.shear[k]);
                if (dxLo > dxHi) continue;
            }
            const double vlo = (x0[k] + dxLo - yhi) / d1, vhi = (x0[k] + dxHi - ylo) / d1;
            if (vhi < *vmin[k] || vlo > *vmax[k]) continue;
            vAny[k][l] = true;
            vLo[k][l] = GridCell(vlo, *vmin[k], *vmax[k], n[k]);
            vHi[k][l] = GridCell(vhi, *vmin[k], *vmax[k], n[k]);
        }
    }
    // The inner loop runs in float: lateral coordinates are relative to the
    // light's centre, so float keeps about 1e-7 of the scene's size.
    const float d1f = float(d1), x00 = float(x0[0]), x01 = float(x0[1]);
    const float validDepth = float(d2max), blockedBefore = float(d1 * (1 - ownTolerance));
    const float hw0 = float(f.halfWidth[0]), hw1 = float(f.halfWidth[1]);
    const float sh0 = float(f.shear[0]), sh1 = float(f.shear[1]);
    const bool correct = params.coverageCorrection && (sh0 * hw0 > 0 || sh1 * hw1 > 0);
    const bool disc = L.shape == LightShape::Disc, gaussian = L.profile == LightProfile::Gaussian;
    const float a0 = float(L.halfExtent[0]), a1 = float(L.halfExtent[1]), r2max = a0 * a0;
    const float negInv2s2 = gaussian ? float(-1 / (2 * L.sigma * L.sigma)) : 0.0f;
    // Weighted visibility per cell of a 12 x 12 partition of the light's
    // bounding box, merged below into B x B strata (B = 1..4 divides 12) as
    // many as the count supports.
    constexpr int kFine = 12;
    const float toCell0 = kFine / (2 * a0), toCell1 = kFine / (2 * a1);
    double sw[kFine * kFine] = {0}, swv[kFine * kFine] = {0};
    uint64_t visited = 0, inside = 0;
    const RayRecord *rec = db.Records();
    for (uint32_t l2 = 0; l2 < m[1]; ++l2)
        for (uint32_t l1 = 0; l1 < m[0]; ++l1) {
            if (!vAny[0][l1] || !vAny[1][l2]) continue;
            for (uint32_t c2 = vLo[1][l2]; c2 <= vHi[1][l2]; ++c2) {
                const uint64_t begin = db.CellBegin(h.Cell(vLo[0][l1], c2, l1, l2));
                const uint64_t end = db.CellEnd(h.Cell(vHi[0][l1], c2, l1, l2));
                visited += end - begin;
                for (uint64_t i = begin; i < end; ++i) {
                    const RayRecord &r = rec[i];
                    const float dx0 = r.y1 + r.v1 * d1f - x00;
                    if (std::fabs(dx0) > hw0) continue;
                    const float dx1 = r.y2 + r.v2 * d1f - x01;
                    if (std::fabs(dx1) > hw1) continue;
                    if (r.d1 < validDepth) continue;  // did not observe every occluder depth
                    const float yp0 = r.y1 + sh0 * dx0, yp1 = r.y2 + sh1 * dx1;
                    const float rr = yp0 * yp0 + yp1 * yp1;
                    if (disc ? rr > r2max : (std::fabs(yp0) > a0 || std::fabs(yp1) > a1)) continue;
                    double w = sampleWeight[i] * (gaussian ? std::exp(rr * negInv2s2) : 1.0f);
                    if (correct) {
                        double cov = LightCoverage(L, yp0, yp1, sh0 * hw0, sh1 * hw1);
                        if (cov <= 1e-3) continue;  // almost unobservable: skip rather than amplify
                        w /= cov;
                    }
                    const int b0 = std::min(int((yp0 + a0) * toCell0), kFine - 1);
                    const int b1 = std::min(int((yp1 + a1) * toCell1), kFine - 1);
                    sw[b1 * kFine + b0] += w;
                    if (r.d2 < 0 || r.d2 >= blockedBefore) swv[b1 * kFine + b0] += w;
                    ++inside;
                }
            }
        }
    if (stats) {
        stats->visited += visited;
        stats->inside += inside;
    }
    if (inside == 0) return false;
    // Post-stratify over the light: the weighted visibility of each cell of a
    // B x B partition of the light, combined with the cells' light weights.
    // Where samples cover the light unevenly (holes in the receivers, image
    // borders, large shears) this removes the bias toward the covered part.
    const int B = std::clamp(int(std::sqrt(double(inside) / 8.0)), 1, std::clamp(params.lightStrata, 1, 4));
    const int per = kFine / B;
    double num = 0, den = 0;
    for (int c1 = 0; c1 < B; ++c1)
        for (int c0 = 0; c0 < B; ++c0) {
            double w = 0, wv = 0;
            for (int j = 0; j < per; ++j)
                for (int i = 0; i < per; ++i) {
                    w += sw[(c1 * per + j) * kFine + c0 * per + i];
                    wv += swv[(c1 * per + j) * kFine + c0 * per + i];
                }
            if (!(w > 0)) continue;
            const double lightWeight = ctx.strata.w[B - 1][c1 * B + c0];
            num += lightWeight * wv / w;
            den += lightWeight;
        }
    if (!(den > 0)) return false;
    *V = std::clamp(num / den, 0.0, 1.0);
    return true;
}

}  // namespace slf
