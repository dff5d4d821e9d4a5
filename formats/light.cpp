#include "light.h"

#include <cstring>

#include <algorithm>
#include <cmath>

namespace slf {

const char *ToString(LightShape s) { return s == LightShape::Rectangle ? "rectangle" : "disc"; }
const char *ToString(LightProfile p) { return p == LightProfile::Uniform ? "uniform" : "gaussian"; }

double Light::Area() const {
    if (shape == LightShape::Rectangle) return 4 * halfExtent[0] * halfExtent[1];
    return M_PI * halfExtent[0] * halfExtent[0];
}

std::string Light::Validate() const {
    for (const Vec3 &v : {centre, e1, e2, n})
        if (!IsFinite(v)) return "light frame has a non-finite component";
    const double tol = 1e-6;
    if (std::fabs(Length(e1) - 1) > tol || std::fabs(Length(e2) - 1) > tol || std::fabs(Length(n) - 1) > tol)
        return StringPrintf("light axes are not unit length (|e1|=%g |e2|=%g |n|=%g)", Length(e1), Length(e2),
                            Length(n));
    if (std::fabs(Dot(e1, e2)) > tol || std::fabs(Dot(e1, n)) > tol || std::fabs(Dot(e2, n)) > tol)
        return "light axes e1, e2, n are not orthogonal";
    if (Dot(Cross(e1, e2), n) < 0) return "light frame is left-handed (need e1 x e2 = n)";
    if (shape != LightShape::Rectangle && shape != LightShape::Disc)
        return StringPrintf("unknown light shape code %u", unsigned(shape));
    if (profile != LightProfile::Uniform && profile != LightProfile::Gaussian)
        return StringPrintf("unknown light profile code %u", unsigned(profile));
    for (double h : halfExtent)
        if (!std::isfinite(h) || h <= 0) return StringPrintf("light size %g must be positive and finite", h);
    if (shape == LightShape::Disc && halfExtent[0] != halfExtent[1])
        return "disc light needs equal half extents (its radius)";
    if (profile == LightProfile::Gaussian && (!std::isfinite(sigma) || sigma <= 0))
        return StringPrintf("gaussian light sigma %g must be positive and finite", sigma);
    if (!std::isfinite(radiance) || radiance < 0)
        return StringPrintf("light radiance %g must be finite and non-negative", radiance);
    return {};
}

void WriteLightBlock(ByteWriter &w, const Light &l) {
    w.U32(uint32_t(l.shape));
    w.U32(uint32_t(l.profile));
    for (const Vec3 &v : {l.centre, l.e1, l.e2, l.n})
        for (int i = 0; i < 3; ++i) w.F64(v[i]);
    w.F64(l.halfExtent[0]);
    w.F64(l.halfExtent[1]);
    w.F64(l.profile == LightProfile::Gaussian ? l.sigma : 0.0);
    w.F64(l.radiance);
}

Light ReadLightBlock(ByteReader &r) {
    const uint64_t start = r.Offset();
    Light l;
    uint32_t shape = r.U32(), profile = r.U32();
    if (shape > 1) r.FailAt(start, StringPrintf("unknown light shape code %u (0 rectangle, 1 disc)", shape));
    if (profile > 1) r.FailAt(start + 4, StringPrintf("unknown light profile code %u (0 uniform, 1 gaussian)", profile));
    l.shape = LightShape(shape);
    l.profile = LightProfile(profile);
    for (Vec3 *v : {&l.centre, &l.e1, &l.e2, &l.n})
        for (int i = 0; i < 3; ++i) (*v)[i] = r.F64();
    l.halfExtent[0] = r.F64();
    l.halfExtent[1] = r.F64();
    l.sigma = r.F64();
    l.radiance = r.F64();
    if (l.profile == LightProfile::Uniform && l.sigma != 0)
        r.FailAt(start + 120, "uniform light must store sigma = 0");
    std::string problem = l.Validate();
    if (!problem.empty()) r.FailAt(start, problem);
    return l;
}

static bool Near(double a, double b, double tol) { return std::fabs(a - b) <= tol * std::max(1.0, std::max(std::fabs(a), std::fabs(b))); }

bool SameLight(const Light &a, const Light &b, double relTol) {
    if (a.shape != b.shape || a.profile != b.profile) return false;
    double scale = std::max({1.0, a.halfExtent[0], a.halfExtent[1]});
    for (int i = 0; i < 3; ++i) {
        if (!Near(a.centre[i], b.centre[i], relTol * scale)) return false;
        if (!Near(a.e1[i], b.e1[i], relTol) || !Near(a.e2[i], b.e2[i], relTol) || !Near(a.n[i], b.n[i], relTol))
            return false;
    }
    return Near(a.halfExtent[0], b.halfExtent[0], relTol) && Near(a.halfExtent[1], b.halfExtent[1], relTol) &&
           Near(a.sigma, b.sigma, relTol) && Near(a.radiance, b.radiance, relTol);
}

std::string Describe(const Light &l) {
    return StringPrintf("%s %s light, centre (%.9g, %.9g, %.9g), e1 (%.9g, %.9g, %.9g), e2 (%.9g, %.9g, %.9g), "
                        "normal (%.9g, %.9g, %.9g), half extents %.9g x %.9g, sigma %.9g, radiance %.9g",
                        ToString(l.profile), ToString(l.shape), l.centre.x, l.centre.y, l.centre.z, l.e1.x, l.e1.y,
                        l.e1.z, l.e2.x, l.e2.y, l.e2.z, l.n.x, l.n.y, l.n.z, l.halfExtent[0], l.halfExtent[1],
                        l.sigma, l.radiance);
}

std::string LightDifference(const Light &a, const Light &b, double relTol) {
    if (SameLight(a, b, relTol)) return "";
    Light rotated = b;
    rotated.e1 = a.e1;
    rotated.e2 = a.e2;
    if (SameLight(a, rotated, relTol))
        return "the same light in a different frame: e1 and e2 differ (the records' x1, x2, y1, y2 are measured "
               "along e1 and e2, so both files must give the same axes)";
    return "";
}

}  // namespace slf

namespace slf {

void WarpToLight(const Light &light, double u, double v, double *y1, double *y2) {
    if (light.shape == LightShape::Rectangle) {
        *y1 = (2 * u - 1) * light.halfExtent[0];
        *y2 = (2 * v - 1) * light.halfExtent[1];
        return;
    }
    double a = 2 * u - 1, b = 2 * v - 1, r, phi;
    if (a == 0 && b == 0) {
        *y1 = *y2 = 0;
        return;
    }
    if (std::fabs(a) > std::fabs(b)) {
        r = a;
        phi = (M_PI / 4) * (b / a);
    } else {
        r = b;
        phi = M_PI / 2 - (M_PI / 4) * (a / b);
    }
    *y1 = light.halfExtent[0] * r * std::cos(phi);
    *y2 = light.halfExtent[0] * r * std::sin(phi);
}

IrradianceQuadrature::IrradianceQuadrature(const Light &light) : normal_(light.n), centre_(light.centre) {
    constexpr int kGrid = 16;
    const double cellArea = light.Area() / (kGrid * kGrid);
    for (int i = 0; i < kGrid; ++i)
        for (int j = 0; j < kGrid; ++j) {
            double y1, y2;
            WarpToLight(light, (i + 0.5) / kGrid, (j + 0.5) / kGrid, &y1, &y2);
            const Vec3 q = light.PointAt(y1, y2) - light.centre;
            x_.push_back(float(q.x));
            y_.push_back(float(q.y));
            z_.push_back(float(q.z));
            weights_.push_back(float(light.radiance * light.Profile(y1, y2) * cellArea));
        }
}

// Branch-free (a point behind the light or the receiver, or at the
// receiver, adds 0), eight points at a time in float (a sum of doubles
// does not vectorize by itself; the result is written as float, and
// float's rounding of these 256 terms is far below it): 7.7% of
// reconstruct's time at 1024x1024 on grids was this sum, one per pixel.
// Positions relative to the light's centre, so float keeps their digits.
// Compiled for x86-64-v3 (AVX2: one register of eight) and for the
// baseline (two of four); the loader picks the one the CPU runs.
__attribute__((target_clones("arch=x86-64-v3", "default"))) double IrradianceQuadrature::Irradiance(Vec3 p,
                                                                                                   Vec3 nrm) const {
    typedef float V8 __attribute__((vector_size(32)));
    typedef int32_t I8 __attribute__((vector_size(32)));
    const size_t n = weights_.size();
    const float px = float(p.x - centre_.x), py = float(p.y - centre_.y), pz = float(p.z - centre_.z);
    const float nx = float(nrm.x), ny = float(nrm.y), nz = float(nrm.z);
    const float lx = float(normal_.x), ly = float(normal_.y), lz = float(normal_.z);
    V8 acc = {0, 0, 0, 0, 0, 0, 0, 0};
    size_t k = 0;
    for (; k + 8 <= n; k += 8) {
        V8 qx, qy, qz, w;
        std::memcpy(&qx, x_.data() + k, sizeof qx);
        std::memcpy(&qy, y_.data() + k, sizeof qy);
        std::memcpy(&qz, z_.data() + k, sizeof qz);
        std::memcpy(&w, weights_.data() + k, sizeof w);
        const V8 dx = px - qx, dy = py - qy, dz = pz - qz;
        const V8 r2 = dx * dx + dy * dy + dz * dz;
        const V8 cosLight = dx * lx + dy * ly + dz * lz;  // both times r
        const V8 cosRecv = -(dx * nx + dy * ny + dz * nz);
        // All bits where the point is seen, else none: the term, which may
        // be inf or NaN where unseen, masked bit by bit.
        const I8 seen = (r2 > 0) & (cosLight > 0) & (cosRecv > 0);
        const V8 term = w * cosLight * cosRecv / (r2 * r2);
        acc += (V8)((I8)term & seen);
    }
    double sum = 0;
    for (int i = 0; i < 8; ++i) sum += acc[i];
    for (; k < n; ++k) {
        const double dx = px - x_[k], dy = py - y_[k], dz = pz - z_[k];
        const double r2 = dx * dx + dy * dy + dz * dz;
        const double cosLight = dx * lx + dy * ly + dz * lz;
        const double cosRecv = -(dx * nx + dy * ny + dz * nz);
        if (r2 > 0 && cosLight > 0 && cosRecv > 0) sum += weights_[k] * cosLight * cosRecv / (r2 * r2);
    }
    return sum;
}


LightStrata ComputeLightStrata(const Light &L) {
    LightStrata strata{};
    constexpr int kQ = 96;  // quadrature points per axis, 4 per fine cell
    for (int i = 0; i < kQ; ++i)
        for (int j = 0; j < kQ; ++j) {
            const double y0 = ((i + 0.5) / kQ * 2 - 1) * L.halfExtent[0], y1 = ((j + 0.5) / kQ * 2 - 1) * L.halfExtent[1];
            strata.fine[(j * kFineStrata / kQ) * kFineStrata + i * kFineStrata / kQ] += L.Profile(y0, y1);
        }
    return strata;
}

}  // namespace slf
