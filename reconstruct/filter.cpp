#include "filter.h"

#include <algorithm>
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

bool GatherFiltered(const RayDatabase &db, const double x0[2], double d1, double d2max, const FilterShape &f,
                    const FilterParams &params, double *V, GatherStats *stats) {
    const RayDbHeader &h = db.Header();
    const Light &L = h.light;
    // v range of rays that cross depth d1 within the box: dx = y + v d1 - x0.
    uint32_t lo[2], hi[2];
    const double *vmin[2] = {&h.v1min, &h.v2min}, *vmax[2] = {&h.v1max, &h.v2max};
    const uint32_t n[2] = {h.gridN1, h.gridN2};
    for (int k = 0; k < 2; ++k) {
        const double reach = f.halfWidth[k] + L.halfExtent[k];
        const double vlo = (x0[k] - reach) / d1, vhi = (x0[k] + reach) / d1;
        if (vhi < *vmin[k] || vlo > *vmax[k]) return false;
        lo[k] = GridCell(vlo, *vmin[k], *vmax[k], n[k]);
        hi[k] = GridCell(vhi, *vmin[k], *vmax[k], n[k]);
    }
    const float validDepth = float(d2max);
    const double hw0 = f.halfWidth[0], hw1 = f.halfWidth[1];
    const double sh0 = f.shear[0], sh1 = f.shear[1];
    const bool correct = params.coverageCorrection && (sh0 * hw0 > 0 || sh1 * hw1 > 0);
    double sumW = 0, sumWV = 0;
    uint64_t visited = 0, inside = 0;
    const RayRecord *rec = db.Records();
    for (uint32_t c2 = lo[1]; c2 <= hi[1]; ++c2) {
        const uint32_t rowBase = c2 * h.gridN1;
        const uint64_t begin = db.CellBegin(rowBase + lo[0]), end = db.CellEnd(rowBase + hi[0]);
        visited += end - begin;
        for (uint64_t i = begin; i < end; ++i) {
            const RayRecord &r = rec[i];
            const double dx0 = r.y1 + double(r.v1) * d1 - x0[0];
            if (std::fabs(dx0) > hw0) continue;
            const double dx1 = r.y2 + double(r.v2) * d1 - x0[1];
            if (std::fabs(dx1) > hw1) continue;
            if (r.d1 < validDepth) continue;  // did not observe every occluder depth
            const double yp0 = r.y1 + sh0 * dx0, yp1 = r.y2 + sh1 * dx1;
            double w = L.Profile(yp0, yp1);
            if (w <= 0) continue;
            if (correct) {
                double cov = LightCoverage(L, yp0, yp1, sh0 * hw0, sh1 * hw1);
                if (cov <= 1e-3) continue;  // almost unobservable: skip rather than amplify
                w /= cov;
            }
            const bool visible = r.d2 < 0 || r.d2 >= d1;
            sumW += w;
            if (visible) sumWV += w;
            ++inside;
        }
    }
    if (stats) {
        stats->visited += visited;
        stats->inside += inside;
    }
    if (!(sumW > 0)) return false;
    *V = std::clamp(sumWV / sumW, 0.0, 1.0);
    return true;
}

}  // namespace slf
