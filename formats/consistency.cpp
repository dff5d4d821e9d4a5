#include "consistency.h"

#include <algorithm>
#include <cmath>
#include <atomic>
#include <exception>
#include <memory>

#include <tbb/parallel_for.h>
#include <tbb/parallel_invoke.h>

#include "error.h"
#include "raydb.h"

namespace slf {

RecordSource RecordsOf(const SampleFile &file, const std::string &name) {
    RecordSource s;
    s.count = file.records.size();
    const SampleRecord *records = file.records.data();
    s.get = [records](uint64_t k) { return records[k]; };
    s.name = name;
    return s;
}

RecordSource RecordsOf(const RayDatabase &db, const std::string &name) {
    const RayDbHeader &h = db.Header();
    auto pixelOf = std::make_shared<std::vector<uint32_t>>(h.count, 0);
    const uint64_t pixels = uint64_t(h.width) * h.height;
    for (uint64_t p = 0; p < pixels; ++p)
        for (const uint32_t *it = db.OwnBegin(uint32_t(p)); it != db.OwnEnd(uint32_t(p)); ++it)
            (*pixelOf)[*it] = uint32_t(p);
    RecordSource s;
    s.count = h.count;
    const RayRecord *records = db.Records();
    s.get = [records, pixelOf](uint64_t k) {
        const RayRecord &r = records[k];
        return SampleRecord{(*pixelOf)[k],
                            float(RayCrossing(r.v1, r.y1, r.d1)),
                            float(RayCrossing(r.v2, r.y2, r.d1)),
                            r.d1,
                            r.y1,
                            r.y2,
                            r.d2};
    };
    s.name = name;
    return s;
}

double ReceiverTolerance(const Light &light, Vec3 P, const float footprint[2]) {
    const double eps = std::ldexp(1.0, -24);
    const double world = std::max({std::fabs(P.x), std::fabs(P.y), std::fabs(P.z)}) +
                         std::max({std::fabs(light.centre.x), std::fabs(light.centre.y), std::fabs(light.centre.z)});
    const double distance = Length(P - light.centre);
    return 8 * eps * (world + distance) + 1e-5 * distance + 0.01 * std::max(footprint[0], footprint[1]);
}

namespace {
struct Expected {
    double x[2], d;
};
Expected ReceiverInLightFrame(const Light &L, const Receivers &rc, uint64_t pixel) {
    const Vec3 P = rc.Position(pixel);
    return {{L.Lateral(P, 0), L.Lateral(P, 1)}, L.Depth(P)};
}
bool Matches(const double x[2], double d, const Expected &e, double tol) {
    return std::fabs(x[0] - e.x[0]) <= tol && std::fabs(x[1] - e.x[1]) <= tol && std::fabs(d - e.d) <= tol;
}
// The mistakes that explain a disagreeing record.
enum Mistake { kRowsFromBottom, kEuclideanDepth, kMirroredFrame, kMistakes };
bool Explains(Mistake m, const SampleRecord &r, const Light &L, const Receivers &rc, double tol) {
    const uint32_t W = rc.width, H = rc.height, x = r.pixel % W, y = r.pixel / W;
    const double rx[2] = {r.x1, r.x2};
    switch (m) {
        case kRowsFromBottom: {
            const uint64_t flipped = uint64_t(H - 1 - y) * W + x;
            if (flipped == r.pixel || !rc.Hit(flipped)) return false;
            float fp[2] = {rc.footprint[0][flipped], rc.footprint[1][flipped]};
            return Matches(rx, r.d1, ReceiverInLightFrame(L, rc, flipped),
                           ReceiverTolerance(L, rc.Position(flipped), fp));
        }
        case kEuclideanDepth: {
            const Expected e = ReceiverInLightFrame(L, rc, r.pixel);
            const double distance = Length(rc.Position(r.pixel) - L.centre);
            return std::fabs(r.d1 - distance) <= tol && std::fabs(rx[0] - e.x[0]) <= tol &&
                   std::fabs(rx[1] - e.x[1]) <= tol;
        }
        case kMirroredFrame: {
            const Expected e = ReceiverInLightFrame(L, rc, r.pixel);
            if (!(std::fabs(r.d1 - e.d) <= tol)) return false;
            // The axes swapped, negated, or both (not the identity).
            for (int swap = 0; swap < 2; ++swap)
                for (int s0 = -1; s0 <= 1; s0 += 2)
                    for (int s1 = -1; s1 <= 1; s1 += 2) {
                        if (!swap && s0 == 1 && s1 == 1) continue;
                        const double a = s0 * e.x[swap ? 1 : 0], b = s1 * e.x[swap ? 0 : 1];
                        if (std::fabs(rx[0] - a) <= tol && std::fabs(rx[1] - b) <= tol) return true;
                    }
            return false;
        }
        default:
            return false;
    }
}
const char *Explanation(Mistake m) {
    switch (m) {
        case kRowsFromBottom:
            return "the pixel index looks counted from the bottom row: it is y * width + x with y down from the "
                   "top row (SAMPLES.md section 1)";
        case kEuclideanDepth:
            return "d1 looks like the distance to the light's centre: it is the depth (P - c) . n along the "
                   "light's normal (SAMPLES.md section 1)";
        case kMirroredFrame:
            return "x1, x2 look measured in a mirrored or rotated light frame: x1 = (P - c) . e1 and "
                   "x2 = (P - c) . e2 with the e1, e2 of the file's light block";
        default:
            return "";
    }
}
std::string Pixel(const Receivers &rc, uint64_t pixel) {
    return StringPrintf("pixel (%llu, %llu)", (unsigned long long)(pixel % rc.width),
                        (unsigned long long)(pixel / rc.width));
}
}  // namespace

std::vector<Finding> CheckRecordPositions(const RecordSource &records, const Receivers &rc,
                                          const std::string &rcName) {
    const Light &L = rc.light;
    const uint64_t pixels = uint64_t(rc.width) * rc.height;
    // Tallies over blocks of records, in parallel (a million-pixel image
    // has millions of records); the first of each kind is the lowest
    // record index, so the messages do not depend on the schedule.
    struct Tally {
        uint64_t noReceiver = 0, disagree = 0, firstNoReceiver = UINT64_MAX, firstBad = UINT64_MAX,
                 firstOutside = UINT64_MAX;
        uint64_t explained[kMistakes] = {};
        void Add(const Tally &o) {
            noReceiver += o.noReceiver, disagree += o.disagree;
            firstNoReceiver = std::min(firstNoReceiver, o.firstNoReceiver);
            firstBad = std::min(firstBad, o.firstBad);
            firstOutside = std::min(firstOutside, o.firstOutside);
            for (int m = 0; m < kMistakes; ++m) explained[m] += o.explained[m];
        }
    };
    constexpr uint64_t kBlock = uint64_t(1) << 16;
    const uint64_t blocks = (records.count + kBlock - 1) / kBlock;
    std::vector<Tally> tally(blocks);
    tbb::parallel_for(uint64_t(0), blocks, [&](uint64_t b) {
        Tally &t = tally[b];
        for (uint64_t k = b * kBlock; k < std::min(records.count, (b + 1) * kBlock); ++k) {
            const SampleRecord r = records.get(k);
            if (r.pixel >= pixels) {
                t.firstOutside = std::min(t.firstOutside, k);
                break;  // reported below; the rest of the block cannot hold a lower index
            }
            if (!rc.Hit(r.pixel)) {
                if (t.noReceiver++ == 0) t.firstNoReceiver = k;
                continue;
            }
            const float fp[2] = {rc.footprint[0][r.pixel], rc.footprint[1][r.pixel]};
            const double tol = ReceiverTolerance(L, rc.Position(r.pixel), fp);
            const double rx[2] = {r.x1, r.x2};
            if (Matches(rx, r.d1, ReceiverInLightFrame(L, rc, r.pixel), tol)) continue;
            if (t.disagree++ == 0) t.firstBad = k;
            for (int m = 0; m < kMistakes; ++m) t.explained[m] += Explains(Mistake(m), r, L, rc, tol);
        }
    });
    Tally all;
    for (const Tally &t : tally) all.Add(t);
    if (all.firstOutside != UINT64_MAX)
        Fail("%s: record %llu: pixel index %u outside the %ux%u image of %s", records.name.c_str(),
             (unsigned long long)all.firstOutside, records.get(all.firstOutside).pixel, rc.width, rc.height,
             rcName.c_str());
    const uint64_t noReceiver = all.noReceiver, disagree = all.disagree, firstNoReceiver = all.firstNoReceiver,
                   firstBad = all.firstBad;
    const uint64_t *explained = all.explained;
    std::vector<Finding> out;
    if (noReceiver > 0) {
        const SampleRecord r = records.get(firstNoReceiver);
        out.push_back({true, "positions",
                       StringPrintf("%s: record %llu: cast from %s, which has no receiver in %s (A = 0); %llu of "
                                    "%llu records come from pixels without a receiver",
                                    records.name.c_str(), (unsigned long long)firstNoReceiver,
                                    Pixel(rc, r.pixel).c_str(), rcName.c_str(), (unsigned long long)noReceiver,
                                    (unsigned long long)records.count)});
    }
    if (disagree > 0) {
        const SampleRecord r = records.get(firstBad);
        const Expected e = ReceiverInLightFrame(L, rc, r.pixel);
        const float fp[2] = {rc.footprint[0][r.pixel], rc.footprint[1][r.pixel]};
        std::string why;
        for (int m = 0; m < kMistakes; ++m)
            if (explained[m] * 10 >= disagree * 9) why = std::string("; ") + Explanation(Mistake(m));
        out.push_back({true, "positions",
                       StringPrintf("%s: record %llu (%s): receiver x1, x2, d1 = (%.9g, %.9g, %.9g), but the "
                                    "pixel's P in %s is (%.9g, %.9g, %.9g) in the light frame (tolerance %.3g); "
                                    "%llu of %llu records disagree with their receivers%s",
                                    records.name.c_str(), (unsigned long long)firstBad, Pixel(rc, r.pixel).c_str(),
                                    r.x1, r.x2, r.d1, rcName.c_str(), e.x[0], e.x[1], e.d,
                                    ReceiverTolerance(L, rc.Position(r.pixel), fp), (unsigned long long)disagree,
                                    (unsigned long long)records.count, why.c_str())});
    }
    return out;
}

std::vector<Finding> CheckFootprints(const Receivers &rc, const std::string &rcName) {
    const Light &L = rc.light;
    const uint32_t W = rc.width, H = rc.height;
    std::vector<Finding> out;
    // At most about a quarter of a million pixels: a subsample of rows
    // suffices for a median (this loop, over every pixel of a 1024x1024
    // image, took 0.07-0.10 s of reconstruct's load in one thread).
    const uint32_t rowStep = std::max<uint32_t>(1, uint32_t((uint64_t(W) * H) >> 18));
    std::vector<float> ratio[2], value[2];
    for (uint32_t y = 0; y + 1 < H; y += rowStep)
        for (uint32_t x = 0; x + 1 < W; ++x) {
            const uint64_t i = uint64_t(y) * W + x, right = i + 1, below = i + W;
            if (!rc.Hit(i) || !rc.Hit(right) || !rc.Hit(below)) continue;
            // One surface: its normals agree.
            if (Dot(rc.Normal(i), rc.Normal(right)) < 0.99 || Dot(rc.Normal(i), rc.Normal(below)) < 0.99) continue;
            const Vec3 dx = rc.Position(right) - rc.Position(i), dy = rc.Position(below) - rc.Position(i);
            for (int k = 0; k < 2; ++k) {
                const Vec3 e = k == 0 ? L.e1 : L.e2;
                const double spacing = std::fabs(Dot(dx, e)) + std::fabs(Dot(dy, e));
                if (spacing > 0) {
                    ratio[k].push_back(float(rc.footprint[k][i] / spacing));
                    value[k].push_back(rc.footprint[k][i]);
                }
            }
        }
    for (int k = 0; k < 2; ++k) {
        const char *channel = k == 0 ? "footprint.U" : "footprint.V";
        if (ratio[k].size() < kFootprintMinPixels) {
            out.push_back({false, "footprint",
                           StringPrintf("%s: %s not checked: %zu pixels have neighbours on the same surface (%llu "
                                        "needed)",
                                        rcName.c_str(), channel, ratio[k].size(),
                                        (unsigned long long)kFootprintMinPixels)});
            continue;
        }
        std::vector<float> &r = ratio[k];
        std::nth_element(r.begin(), r.begin() + long(r.size() / 2), r.end());
        const double median = r[r.size() / 2];
        if (median >= kFootprintRatioMin && median <= kFootprintRatioMax) {
            out.push_back({false, "footprint",
                           StringPrintf("%s: %s is %.4g times the spacing of neighbouring receivers along %s "
                                        "(median over %zu pixels)",
                                        rcName.c_str(), channel, median, k == 0 ? "e1" : "e2", r.size())});
            continue;
        }
        // A footprint of about one, whatever the scene's units, is one pixel.
        std::vector<float> &v = value[k];
        std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
        const double typical = v[v.size() / 2];
        const std::string inPixels =
            typical >= 0.3 && typical <= 3 ? StringPrintf("; its values, about %.3g, look given in pixels", typical)
                                           : std::string();
        out.push_back(
            {true, "footprint",
             StringPrintf("%s: %s is %.4g times the spacing of neighbouring receivers along %s (median over %zu "
                          "pixels of one surface; allowed %g to %g): the footprint is in world units, the extent "
                          "along e1 and e2 of the pixel's parallelogram on the surface (RECEIVERS.md section 2)%s",
                          rcName.c_str(), channel, median, k == 0 ? "e1" : "e2", r.size(), kFootprintRatioMin,
                          kFootprintRatioMax, inPixels.c_str())});
    }
    return out;
}

namespace {
// One ray for the crossing test, in double.
struct CrossRay {
    double y[2], v[2], d1, d2;  // d2 < 0: reached its receiver unblocked
};
CrossRay ToCrossRay(const SampleRecord &r) {
    CrossRay c;
    c.y[0] = r.y1, c.y[1] = r.y2;
    c.v[0] = RayV(r.x1, r.y1, r.d1), c.v[1] = RayV(r.x2, r.y2, r.d1);
    c.d1 = r.d1;
    c.d2 = IsOccluderHit(r.d2, r.d1) ? double(r.d2) : -1.0;
    return c;
}
struct CrossHit {
    double p[2], D, radius;
    uint64_t record;
};
}  // namespace

std::vector<Finding> CheckHitConsistency(const RecordSource &records, const Receivers &rc) {
    std::vector<Finding> out;
    if (records.count == 0) return out;
    // A deterministic subset: the records of a window of pixels at the
    // image's centre holding about kMaxRays of them (all where there are
    // fewer). A window, not every step-th record, so the rays near a hit
    // keep their full density: the crossings per hit then depend on the
    // rays per pixel, not on the resolution.
    constexpr uint64_t kMaxRays = uint64_t(1) << 18, kMaxHits = uint64_t(1) << 12;
    const uint64_t pixels = uint64_t(rc.width) * rc.height;
    const double fraction = std::min(1.0, double(kMaxRays) / double(records.count));
    uint32_t windowLo[2], windowHi[2];
    for (int a = 0; a < 2; ++a) {
        const uint32_t side = a == 0 ? rc.width : rc.height;
        const uint32_t keep = std::max<uint32_t>(1, uint32_t(std::ceil(side * std::sqrt(fraction))));
        windowLo[a] = (side - std::min(keep, side)) / 2;
        windowHi[a] = windowLo[a] + std::min(keep, side);
    }
    // The window's records in record order, found by blocks in parallel
    // (one thread took 0.03-0.06 s over a million records).
    constexpr uint64_t kBlock = uint64_t(1) << 16;
    const uint64_t blocks = (records.count + kBlock - 1) / kBlock;
    std::vector<std::vector<uint64_t>> inWindow(blocks);
    tbb::parallel_for(uint64_t(0), blocks, [&](uint64_t b) {
        for (uint64_t k = b * kBlock; k < std::min(records.count, (b + 1) * kBlock); ++k) {
            const SampleRecord r = records.get(k);
            const uint32_t x = r.pixel % rc.width, y = r.pixel / rc.width;
            if (x < windowLo[0] || x >= windowHi[0] || y < windowLo[1] || y >= windowHi[1]) continue;
            inWindow[b].push_back(k);
        }
    });
    std::vector<CrossRay> rays;
    std::vector<uint64_t> rayRecord;
    for (const std::vector<uint64_t> &block : inWindow)
        for (uint64_t k : block) {
            rays.push_back(ToCrossRay(records.get(k)));
            rayRecord.push_back(k);
        }
    uint64_t occluded = 0;
    for (const CrossRay &r : rays) occluded += r.d2 >= 0;
    std::vector<CrossHit> hits;
    const uint64_t hitStep = std::max<uint64_t>(1, occluded / kMaxHits);
    uint64_t seen = 0;
    for (size_t i = 0; i < rays.size(); ++i) {
        const CrossRay &r = rays[i];
        if (!(r.d2 >= 0) || seen++ % hitStep != 0) continue;
        const SampleRecord s = records.get(rayRecord[i]);
        if (s.pixel >= pixels || !rc.Hit(s.pixel)) continue;
        const double fp = 0.5 * (rc.footprint[0][s.pixel] + rc.footprint[1][s.pixel]);
        hits.push_back({{RayCrossing(r.v[0], r.y[0], r.d2), RayCrossing(r.v[1], r.y[1], r.d2)},
                        r.d2,
                        kCrossingRadius * fp,
                        uint64_t(i)});
    }
    if (hits.empty()) return out;
    // Rays steeper than most are left out: they would widen every slab's
    // search window for few crossings.
    double vcap[2];
    for (int a = 0; a < 2; ++a) {
        std::vector<double> av;
        av.reserve(rays.size());
        for (const CrossRay &r : rays) av.push_back(std::fabs(r.v[a]));
        std::nth_element(av.begin(), av.begin() + long(av.size() * 99 / 100), av.end());
        vcap[a] = av[av.size() * 99 / 100];
    }
    std::sort(hits.begin(), hits.end(), [](const CrossHit &a, const CrossHit &b) { return a.D < b.D; });
    // Slabs of hits by depth: each puts the rays at its middle depth into a
    // grid of cells the size of its search window. A slab holds at most
    // 1/8 of the hits and spans at most 1/16 of their depth range or the
    // depth over which the steepest kept ray moves by four hit radii,
    // whichever is more: a slab across two occluder layers would have a
    // window as wide as the layers are apart, and every hit of it would
    // read most of the rays, while each slab passes over all the rays once
    // (32 slabs of equal counts: 0.65 s at 1024x1024 on the grids; these:
    // 0.08 s). Any partition finds the same crossings (checked: the same
    // pairs and free counts on grids, trees and complex).
    double radiusMax = 0;
    for (const CrossHit &h : hits) radiusMax = std::max(radiusMax, h.radius);
    const double vmax = std::max(vcap[0], vcap[1]);
    const double extentCap = std::max((hits.back().D - hits.front().D) / 16,
                                      vmax > 0 ? 8 * radiusMax / vmax : INFINITY);
    const size_t countCap = std::max<size_t>(1, (hits.size() + 7) / 8);
    std::vector<size_t> slabStart = {0};
    for (size_t h = 1; h < hits.size(); ++h)
        if (h - slabStart.back() >= countCap || hits[h].D - hits[slabStart.back()].D > extentCap)
            slabStart.push_back(h);
    slabStart.push_back(hits.size());
    const size_t kSlabs = slabStart.size() - 1;
    std::atomic<uint64_t> pairsTotal{0}, freeTotal{0};
    tbb::parallel_for(size_t(0), kSlabs, [&](size_t s) {
        const size_t begin = slabStart[s], end = slabStart[s + 1];
        if (begin == end) return;
        uint64_t pairs = 0, free = 0;
        std::vector<uint32_t> cellStart, cellRays;
        const double Dlo = hits[begin].D, Dhi = hits[end - 1].D, Ds = 0.5 * (Dlo + Dhi);
        double radius = 0, lo[2] = {INFINITY, INFINITY}, hi[2] = {-INFINITY, -INFINITY};  // the slab's box
        for (size_t h = begin; h < end; ++h) {
            radius = std::max(radius, hits[h].radius);
            for (int a = 0; a < 2; ++a) lo[a] = std::min(lo[a], hits[h].p[a]), hi[a] = std::max(hi[a], hits[h].p[a]);
        }
        double window[2], cell[2];
        uint32_t n[2];
        for (int a = 0; a < 2; ++a) {
            window[a] = radius + vcap[a] * 0.5 * (Dhi - Dlo);
            lo[a] -= window[a], hi[a] += window[a];
        }
        // The rays at the slab's middle depth inside its box.
        std::vector<uint32_t> member;
        std::vector<double> memberAt;
        for (size_t j = 0; j < rays.size(); ++j) {
            const CrossRay &r = rays[j];
            if (r.d1 < Dlo || std::fabs(r.v[0]) > vcap[0] || std::fabs(r.v[1]) > vcap[1]) continue;
            const double m0 = RayCrossing(r.v[0], r.y[0], Ds), m1 = RayCrossing(r.v[1], r.y[1], Ds);
            if (m0 < lo[0] || m0 > hi[0] || m1 < lo[1] || m1 > hi[1]) continue;
            member.push_back(uint32_t(j));
            memberAt.push_back(m0);
            memberAt.push_back(m1);
        }
        // Cells at least the window (a query reads at most 3 x 3), and no
        // more than a quarter as many as the rays (the grid stays small).
        for (int a = 0; a < 2; ++a)
            n[a] = uint32_t(std::clamp(std::ceil((hi[a] - lo[a]) / std::max(window[a], 1e-300)), 1.0, 1024.0));
        while (uint64_t(n[0]) * n[1] > std::max<uint64_t>(1, member.size() / 4)) {
            if (n[0] > 1) n[0] = (n[0] + 1) / 2;
            if (n[1] > 1) n[1] = (n[1] + 1) / 2;
            if (n[0] == 1 && n[1] == 1) break;
        }
        for (int a = 0; a < 2; ++a) cell[a] = std::max((hi[a] - lo[a]) / n[a], 1e-300);
        auto cellOf = [&](double m, int a) { return uint32_t(std::clamp((m - lo[a]) / cell[a], 0.0, n[a] - 1.0)); };
        cellStart.assign(size_t(n[0]) * n[1] + 1, 0);
        std::vector<uint32_t> memberCell(member.size());
        for (size_t i = 0; i < member.size(); ++i)
            memberCell[i] = cellOf(memberAt[2 * i + 1], 1) * n[0] + cellOf(memberAt[2 * i], 0);
        for (uint32_t c : memberCell) ++cellStart[c + 1];
        for (size_t c = 1; c < cellStart.size(); ++c) cellStart[c] += cellStart[c - 1];
        cellRays.assign(member.size(), 0);
        {
            std::vector<uint32_t> fill(cellStart.begin(), cellStart.end() - 1);
            for (size_t i = 0; i < member.size(); ++i) cellRays[fill[memberCell[i]]++] = member[i];
        }
        for (size_t h = begin; h < end; ++h) {
            const CrossHit &hit = hits[h];
            const uint32_t c0lo = cellOf(hit.p[0] - window[0], 0), c0hi = cellOf(hit.p[0] + window[0], 0);
            const uint32_t c1lo = cellOf(hit.p[1] - window[1], 1), c1hi = cellOf(hit.p[1] + window[1], 1);
            for (uint32_t c1 = c1lo; c1 <= c1hi; ++c1)
                for (uint32_t c0 = c0lo; c0 <= c0hi; ++c0) {
                    const uint32_t c = c1 * n[0] + c0;
                    for (uint32_t i = cellStart[c]; i < cellStart[c + 1]; ++i) {
                        const uint32_t j = cellRays[i];
                        if (j == hit.record) continue;
                        const CrossRay &r = rays[j];
                        // It must go on past the hit's depth: a ray that ends
                        // there is a receiver on the hit's surface, lit.
                        if (r.d1 < hit.D + 2 * kCrossingDepthSlack * hit.radius) continue;
                        const double e0 = RayCrossing(r.v[0], r.y[0], hit.D) - hit.p[0];
                        const double e1 = RayCrossing(r.v[1], r.y[1], hit.D) - hit.p[1];
                        if (e0 * e0 + e1 * e1 > hit.radius * hit.radius) continue;
                        ++pairs;
                        const bool blocked = r.d2 >= 0 && r.d2 <= hit.D + kCrossingDepthSlack * hit.radius;
                        free += !blocked;
                    }
                }
        }
        pairsTotal += pairs;
        freeTotal += free;
    });
    const uint64_t pairs = pairsTotal, free = freeTotal;
    const double freeFraction = pairs > 0 ? double(free) / double(pairs) : 0;
    if (pairs < kCrossingMinPairs) {
        out.push_back({false, "hits",
                       StringPrintf("%s: occluder hits not checked against crossing rays: %llu crossings within "
                                    "%g footprints of a hit (%llu needed)",
                                    records.name.c_str(), (unsigned long long)pairs, kCrossingRadius,
                                    (unsigned long long)kCrossingMinPairs)});
    } else if (freeFraction > kCrossingMaxViolations) {
        out.push_back(
            {true, "hits",
             StringPrintf("%s: occluder depths disagree with the rays that cross the hits: %.0f%% of %llu rays "
                          "passing within %g footprints of another ray's hit, at its depth, were not blocked there "
                          "(a consistent file has under %.0f%%): d2 is the depth of the hit nearest the light, "
                          "measured from the light (0 at the light, d1 at the receiver; SAMPLES.md section 4)",
                          records.name.c_str(), 100 * freeFraction, (unsigned long long)pairs, kCrossingRadius,
                          100 * kCrossingMaxViolations)});
    } else {
        out.push_back({false, "hits",
                       StringPrintf("%s: %.1f%% of %llu rays crossing another ray's hit passed it unblocked "
                                    "(at most %.0f%% allowed)",
                                    records.name.c_str(), 100 * freeFraction, (unsigned long long)pairs,
                                    100 * kCrossingMaxViolations)});
    }
    return out;
}

std::vector<Finding> CheckStratification(const RecordSource &records, const Receivers &rc) {
    std::vector<Finding> out;
    const uint32_t W = rc.width, H = rc.height;
    const Light &L = rc.light;
    // Each pixel's first record's light point, in a 4 x 4 partition of the
    // light's bounding box.
    std::vector<int8_t> firstCell(uint64_t(W) * H, -1);
    for (uint64_t k = 0; k < records.count; ++k) {
        const SampleRecord r = records.get(k);
        if (r.pixel >= firstCell.size() || firstCell[r.pixel] >= 0) continue;
        const int c0 = std::clamp(int((r.y1 / L.halfExtent[0] + 1) * 2), 0, 3);
        const int c1 = std::clamp(int((r.y2 / L.halfExtent[1] + 1) * 2), 0, 3);
        firstCell[r.pixel] = int8_t(c1 * 4 + c0);
    }
    // Aligned 4 x 4 pixel blocks whose pixels all cast rays: how many of
    // them share the most crowded light cell.
    double sumMax = 0;
    uint64_t blocks = 0;
    for (uint32_t by = 0; by + 4 <= H; by += 4)
        for (uint32_t bx = 0; bx + 4 <= W; bx += 4) {
            int count[16] = {};
            bool full = true;
            for (uint32_t y = by; y < by + 4 && full; ++y)
                for (uint32_t x = bx; x < bx + 4; ++x) {
                    const int8_t c = firstCell[uint64_t(y) * W + x];
                    if (c < 0) {
                        full = false;
                        break;
                    }
                    ++count[c];
                }
            if (!full) continue;
            sumMax += *std::max_element(count, count + 16);
            ++blocks;
        }
    if (blocks == 0) return out;
    const double meanMax = sumMax / double(blocks);
    const bool shared = meanMax > 6;
    out.push_back({false, "stratification",
                   StringPrintf("%s: the first rays of the 16 pixels of a 4x4 block leave a 4x4 partition of the "
                                "light with at most %.2f in one cell, on average over %llu blocks (bin/sample's: "
                                "about 2 at 1 spp, 3 at 4 spp; 16: every pixel the same points)%s",
                                records.name.c_str(), meanMax, (unsigned long long)blocks,
                                shared ? ". Warning: neighbouring pixels share light points, so the filters that "
                                         "average them keep their error; give each pixel its share of one "
                                         "stratified set (SAMPLES.md section 2.5)"
                                       : "")});
    return out;
}

void CheckPair(const RecordSource &records, const Receivers &rc, const std::string &rcName) {
    // The three checks at once (the footprints' and the hits' are mostly
    // serial), then their findings in a fixed order: the first error in it
    // is the one reported, whatever finished first.
    std::vector<Finding> found[3];
    std::exception_ptr failed[3];
    auto run = [&](int check) {
        try {
            found[check] = check == 0   ? CheckRecordPositions(records, rc, rcName)
                           : check == 1 ? CheckFootprints(rc, rcName)
                                        : CheckHitConsistency(records, rc);
        } catch (...) {
            failed[check] = std::current_exception();
        }
    };
    tbb::parallel_invoke([&] { run(0); }, [&] { run(1); }, [&] { run(2); });
    for (int check = 0; check < 3; ++check) {
        if (failed[check]) std::rethrow_exception(failed[check]);
        for (const Finding &f : found[check])
            if (f.error) throw Error(f.text);
    }
}

}  // namespace slf
