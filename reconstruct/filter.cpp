#include "filter.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>

#include "error.h"

namespace slf {

FilterShape ComputeFilterShape(double d1, const double footprint[2], double d2min, double d2max, const Light &light,
                               const FilterParams &params) {
    FilterShape f;
    if (!(d1 > d2max)) return f;  // near field: Monte Carlo only
    const double maxRadius = params.maxRadiusPixels > 0 ? params.maxRadiusPixels : AutoMaxRadius(1);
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
            f.halfWidth[k] = std::min(0.5 * widthSheared, maxRadius * fp);
            f.shear[k] = sAvg;  // eq. 10: primalShear = -s_avg (sign: y' = y + s dx)
            // Both y and y' = y + s dx lie on the light, so |dx| <= 2 a / s:
            // beyond that no sample can have weight (lossless clamp).
            if (sAvg > 0) f.halfWidth[k] = std::min(f.halfWidth[k], 2 * light.halfExtent[k] / sAvg);
        }
    }
    return f;
}

double AutoBandlimit(double raysPerPixel) {
    return std::clamp(kAutoBandlimitAtOneRay * std::cbrt(std::max(raysPerPixel, 0.0)), 1.0, 64.0);
}

uint64_t AutoMinSamples(double raysPerPixel) {
    return uint64_t(std::llround(32 * std::sqrt(std::max(raysPerPixel, 1.0))));
}

double AutoMaxRadius(double raysPerPixel) {
    return std::clamp(kAutoMaxRadiusAtOneRay * std::pow(std::max(raysPerPixel, 1e-3), -0.25), 2.0, 48.0);
}

uint64_t AutoMaxCandidates(double raysPerPixel) {
    return uint64_t(4096 * std::cbrt(std::max(raysPerPixel, 1.0)));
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
                if (B == 1) bw.fine[(j * kFineStrata / kQ) * kFineStrata + i * kFineStrata / kQ] += L.Profile(y0, y1);
            }
    return bw;
}

int RankLayersBelow(double keep) {
    int layers = 1;  // layer j >= 1 starts at 2^(j-1) / 64
    while (layers < kRankLayers && double(1u << (layers - 1)) / 64 < keep) ++layers;
    return layers;
}

namespace {
int RankLayer(float rank) {
    int j = 0;
    while (j + 1 < kRankLayers && rank >= float(1u << j) / 64) ++j;
    return j;
}
}  // namespace

GatherGrid ChooseGatherGrid(double dRef, const double pMin[2], const double pMax[2], uint64_t records,
                            const Light &light, const std::vector<GatherHint> &hints, uint32_t lightCells) {
    GatherGrid g;
    g.dRef = dRef;
    double span[2];
    for (int k = 0; k < 2; ++k) {
        g.pMin[k] = pMin[k];
        g.pMax[k] = pMax[k];
        span[k] = std::max(pMax[k] - pMin[k], 1e-9 * (std::fabs(pMin[k]) + std::fabs(pMax[k]) + 1));
    }
    const double n = double(std::max<uint64_t>(records, 1)), area = span[0] * span[1];
    // Square p cells holding perCell records on average in each of L x L
    // light cells, no more cells than records (unless the light cells alone
    // outnumber them).
    auto make = [&](uint32_t L, double perCell) {
        GatherGrid c = g;
        c.lightN[0] = c.lightN[1] = L;
        const double side = std::sqrt(area * L * L * perCell / n);
        for (int k = 0; k < 2; ++k) c.pN[k] = uint32_t(std::clamp(std::ceil(span[k] / side), 1.0, 65536.0));
        while (c.CellCount() > std::max<uint64_t>(records, 1) && (c.pN[0] > 1 || c.pN[1] > 1))
            for (int k = 0; k < 2; ++k) c.pN[k] = std::max(1u, c.pN[k] / 2);
        return c;
    };
    if (hints.empty()) return make(lightCells ? lightCells : 8, 2);
    // Modelled cost of one gather (measured on this machine, 2026-12: about
    // 50 ns a run of contiguous cells, 2 ns a record read).
    constexpr double kRunNs = 50, kRecordNs = 2;
    double best = INFINITY;
    GatherGrid chosen = make(lightCells ? lightCells : 8, 2);
    for (uint32_t L : {1u, 2u, 4u, 8u}) {
        if (lightCells && L != lightCells) continue;
        for (double perCell : {1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0}) {
            const GatherGrid c = make(L, perCell);
            const double cell[2] = {span[0] / c.pN[0], span[1] / c.pN[1]};
            const double density = n / (area * L * L);  // records per unit of p area, per light cell
            double cost = 0;
            for (const GatherHint &h : hints) {
                if (!(h.d1 > 0)) continue;
                double width[2];
                for (int k = 0; k < 2; ++k) {
                    const double lightCell = 2 * light.halfExtent[k] / L;
                    width[k] = std::min(span[k], 2 * h.halfWidth[k] * dRef / h.d1 +
                                                     lightCell * std::fabs(dRef - h.d1) / h.d1);
                }
                const double rows = std::min(double(c.pN[1]), width[1] / cell[1] + 1);
                const double read = density * (width[0] + cell[0]) * (width[1] + cell[1]);
                cost += double(L) * L * (rows * kRunNs + read * kRecordNs);
            }
            if (cost < best) best = cost, chosen = c;
        }
    }
    return chosen;
}

GatherContext::GatherContext(const RayDatabase &database, const std::vector<GatherHint> &hints,
                             uint32_t lightCells)
    : db(database), strata(ComputeLightStrata(database.Header().light)) {
    const RayDbHeader &h = db.Header();
    const Light &L = h.light;
    const uint64_t N = h.indexedCount;
    if (N >= UINT32_MAX)
        Fail("ray database: %llu records in the grid; reconstruct handles at most %u", (unsigned long long)N,
             UINT32_MAX - 1);
    std::vector<float> sampleWeight(N, 1.0f);
    const uint64_t pixels = uint64_t(h.width) * h.height;
    for (uint64_t p = 0; p < pixels; ++p) {
        uint64_t n = 0;  // the pixel's rays in the grid
        for (const uint32_t *it = db.OwnBegin(uint32_t(p)); it != db.OwnEnd(uint32_t(p)); ++it) n += *it < N;
        for (const uint32_t *it = db.OwnBegin(uint32_t(p)); it != db.OwnEnd(uint32_t(p)); ++it)
            if (*it < N) sampleWeight[*it] = float(1.0 / double(std::max<uint64_t>(n, 1)));
    }
    const RayRecord *rec = db.Records();
    // The reference depth: the median receiver depth of the records.
    double dRef = 1;
    if (N > 0) {
        std::vector<float> depths(N);
        for (uint64_t i = 0; i < N; ++i) depths[i] = rec[i].d1;
        std::nth_element(depths.begin(), depths.begin() + N / 2, depths.end());
        if (depths[N / 2] > 0) dRef = depths[N / 2];
    }
    auto lateral = [&](const RayRecord &x, int k) {
        return k == 0 ? double(x.y1) + double(x.v1) * dRef : double(x.y2) + double(x.v2) * dRef;
    };
    double pMin[2] = {0, 0}, pMax[2] = {1, 1};
    if (N > 0)
        for (int k = 0; k < 2; ++k) {
            pMin[k] = INFINITY, pMax[k] = -INFINITY;
            for (uint64_t i = 0; i < N; ++i) {
                const double p = lateral(rec[i], k);
                pMin[k] = std::min(pMin[k], p), pMax[k] = std::max(pMax[k], p);
            }
        }
    grid = ChooseGatherGrid(dRef, pMin, pMax, N, L, hints, lightCells);
    std::vector<uint32_t> cellOf(N);
    for (uint64_t i = 0; i < N; ++i)
        cellOf[i] = uint32_t(grid.Cell(GridCell(lateral(rec[i], 0), grid.pMin[0], grid.pMax[0], grid.pN[0]),
                                       GridCell(lateral(rec[i], 1), grid.pMin[1], grid.pMax[1], grid.pN[1]),
                                       GridCell(rec[i].y1, -L.halfExtent[0], L.halfExtent[0], grid.lightN[0]),
                                       GridCell(rec[i].y2, -L.halfExtent[1], L.halfExtent[1], grid.lightN[1])));
    // Counting sort of the grid's records by (layer, cell), stable.
    const uint64_t cells = grid.CellCount(), stride = cells + 1;
    cellStart.assign(kRankLayers * stride, 0);
    allStart.assign(stride, 0);
    std::vector<uint8_t> layerOf(N);
    for (uint64_t i = 0; i < N; ++i) {
        layerOf[i] = uint8_t(RankLayer(RecordRank(i)));
        ++cellStart[layerOf[i] * stride + cellOf[i] + 1];
        ++allStart[cellOf[i] + 1];
    }
    for (uint64_t c = 0; c < cells; ++c) allStart[c + 1] += allStart[c];
    uint32_t total = 0;
    for (int j = 0; j < kRankLayers; ++j)
        for (uint64_t c = 0; c < stride; ++c) {
            const uint32_t count = cellStart[j * stride + c];
            cellStart[j * stride + c] = total;
            total += count;
        }
    // cellStart[j * stride + c + 1] now is where layer j's cell c starts;
    // filling advances it to where the cell ends, which is where cell c + 1
    // starts.
    records.resize(N);
    for (uint64_t i = 0; i < N; ++i) {
        const RayRecord &x = rec[i];
        records[cellStart[layerOf[i] * stride + cellOf[i] + 1]++] = {x.v1, x.v2, x.y1, x.y2, x.d1, x.d2,
                                                                     sampleWeight[i], RecordRank(i)};
    }
}

VisitRanges ComputeVisitRanges(const GatherContext &ctx, const FilterQuery &q) {
    const GatherGrid &g = ctx.grid;
    const Light &L = ctx.db.Header().light;
    const FilterShape &f = q.shape;
    VisitRanges r;
    // A record's dx at depth d1 is p d1 / dRef + y t - x0 with t = 1 - d1 / dRef.
    const double t = 1 - q.d1 / g.dRef, scale = g.dRef / q.d1;
    for (int k = 0; k < 2; ++k) {
        const double a = L.halfExtent[k], cell = 2 * a / g.lightN[k], span = g.pMax[k] - g.pMin[k];
        // Float rounding of the filters' own test and of p.
        const double pad = 1e-5 * (std::fabs(g.pMin[k]) + std::fabs(g.pMax[k]) + span +
                                   (std::fabs(q.x0[k]) + a + f.halfWidth[k]) * scale);
        for (uint32_t l = 0; l < g.lightN[k]; ++l) {
            r.any[k][l] = false;
            // Slack for records at the light's edge (stored within 1e-5).
            const double ylo = -a * (1 + 1e-5) + l * cell, yhi = ylo + cell + 2e-5 * a;
            double dxLo = -f.halfWidth[k], dxHi = f.halfWidth[k];
            if (f.shear[k] > 0) {
                dxLo = std::max(dxLo, (-a - yhi) / f.shear[k]);
                dxHi = std::min(dxHi, (a - ylo) / f.shear[k]);
                if (dxLo > dxHi) continue;
            }
            const double ytLo = std::min(ylo * t, yhi * t), ytHi = std::max(ylo * t, yhi * t);
            const double plo = (q.x0[k] + dxLo - ytHi) * scale - pad, phi = (q.x0[k] + dxHi - ytLo) * scale + pad;
            if (phi < g.pMin[k] || plo > g.pMax[k]) continue;
            r.any[k][l] = true;
            r.lo[k][l] = GridCell(plo, g.pMin[k], g.pMax[k], g.pN[k]);
            r.hi[k][l] = GridCell(phi, g.pMin[k], g.pMax[k], g.pN[k]);
        }
    }
    return r;
}

void MergeVisitRanges(VisitRanges *into, const VisitRanges &r, const GatherGrid &g) {
    for (int k = 0; k < 2; ++k)
        for (uint32_t l = 0; l < g.lightN[k]; ++l) {
            if (!r.any[k][l]) continue;
            if (!into->any[k][l]) {
                into->any[k][l] = true;
                into->lo[k][l] = r.lo[k][l];
                into->hi[k][l] = r.hi[k][l];
            } else {
                into->lo[k][l] = std::min(into->lo[k][l], r.lo[k][l]);
                into->hi[k][l] = std::max(into->hi[k][l], r.hi[k][l]);
            }
        }
}

uint64_t VisitCellCount(const VisitRanges &r, const GatherGrid &g) {
    uint64_t span[2] = {0, 0};
    for (int k = 0; k < 2; ++k)
        for (uint32_t l = 0; l < g.lightN[k]; ++l)
            if (r.any[k][l]) span[k] += r.hi[k][l] - r.lo[k][l] + 1;
    return span[0] * span[1];
}

namespace {
// Calls visit(begin, end) for each contiguous run of cells the ranges
// cover (per light cell and p2 cell, the p1 cells lo..hi; p1 is fastest in
// the cell order), with begin and end taken from start (cells + 1 offsets).
template <typename Visit>
void ForEachRunIn(const GatherGrid &g, const uint32_t *start, const VisitRanges &r, Visit &&visit) {
    for (uint32_t l2 = 0; l2 < g.lightN[1]; ++l2)
        for (uint32_t l1 = 0; l1 < g.lightN[0]; ++l1) {
            if (!r.any[0][l1] || !r.any[1][l2]) continue;
            for (uint32_t c2 = r.lo[1][l2]; c2 <= r.hi[1][l2]; ++c2)
                visit(start[g.Cell(r.lo[0][l1], c2, l1, l2)], start[g.Cell(r.hi[0][l1], c2, l1, l2) + 1]);
        }
}

// The same runs in each of the first `layers` rank layers.
template <typename Visit>
void ForEachLayerRun(const GatherContext &ctx, const VisitRanges &r, int layers, Visit &&visit) {
    const uint64_t stride = ctx.grid.CellCount() + 1;
    for (int j = 0; j < layers; ++j) ForEachRunIn(ctx.grid, ctx.cellStart.data() + j * stride, r, visit);
}
}  // namespace

uint64_t VisitRecordCount(const GatherContext &ctx, const VisitRanges &r) {
    uint64_t total = 0;
    ForEachRunIn(ctx.grid, ctx.allStart.data(), r, [&](uint32_t b, uint32_t e) { total += e - b; });
    return total;
}

float RecordRank(uint64_t i) {
    // Wellons' lowbias32 integer hash; its top 24 bits as a float in [0, 1).
    uint32_t x = uint32_t(i) ^ uint32_t(i >> 32) * 0x9e3779b9u;
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return float(x >> 8) * (1.0f / 16777216.0f);
}

double KeepFraction(uint64_t records, uint64_t maxCandidates) {
    return maxCandidates > 0 && records > maxCandidates ? double(maxCandidates) / double(records) : 1.0;
}

TileBounds BoundsOf(const FilterQuery &q, double keep) {
    TileBounds b;
    for (int k = 0; k < 2; ++k) {
        b.x0lo[k] = b.x0hi[k] = q.x0[k];
        b.halfWidth[k] = q.shape.halfWidth[k];
    }
    b.d1lo = b.d1hi = q.d1;
    b.validDepth = q.d2max;
    b.keep = keep;
    return b;
}

void MergeTileBounds(TileBounds *into, const TileBounds &b) {
    for (int k = 0; k < 2; ++k) {
        into->x0lo[k] = std::min(into->x0lo[k], b.x0lo[k]);
        into->x0hi[k] = std::max(into->x0hi[k], b.x0hi[k]);
        into->halfWidth[k] = std::max(into->halfWidth[k], b.halfWidth[k]);
    }
    into->d1lo = std::min(into->d1lo, b.d1lo);
    into->d1hi = std::max(into->d1hi, b.d1hi);
    into->validDepth = std::min(into->validDepth, b.validDepth);
    into->keep = std::max(into->keep, b.keep);
}

void CollectCandidates(const GatherContext &ctx, const VisitRanges &r, const TileBounds *bounds,
                       CandidateBuffer *out) {
    // Only the rank layers some filter keeps anything of.
    const int layers = bounds ? RankLayersBelow(bounds->keep) : kRankLayers;
    // The runs first, then their records: the cell lookups of one run do not
    // wait for the records of the last, and the next runs' records are
    // prefetched (short runs at scattered places: latency-bound otherwise).
    uint64_t total = 0;
    out->runs.clear();
    ForEachLayerRun(ctx, r, layers, [&](uint32_t b, uint32_t e) {
        if (e > b) out->runs.push_back({b, e});
        total += e - b;
    });
    out->read = total;
    // Only a tile where some filter keeps a subset needs its candidates in
    // rank order (and a caller without tile bounds, whose keep is unknown
    // here); otherwise pass 1 writes the buffer itself and every filter
    // reads all of it.
    const bool sortByRank = !bounds || bounds->keep < 1;
    const size_t capacity = size_t(total);
    for (std::vector<float> *a : {&out->v1, &out->v2, &out->y1, &out->y2, &out->d1, &out->d2, &out->w, &out->rank})
        if (a->size() < capacity) a->resize(capacity);
    // Pass 1: the records that pass, in database order, into the buffer or
    // (to be sorted) into scratch.
    constexpr int kArrays = 8;
    float *tv1 = out->v1.data(), *tv2 = out->v2.data(), *ty1 = out->y1.data(), *ty2 = out->y2.data(),
          *td1 = out->d1.data(), *td2 = out->d2.data(), *tw = out->w.data(), *trank = out->rank.data();
    if (sortByRank) {
        if (out->scratch.size() < capacity * kArrays) out->scratch.resize(capacity * kArrays);
        if (out->bucket.size() < capacity) out->bucket.resize(capacity);
        float *t = out->scratch.data();
        tv1 = t, tv2 = t + capacity, ty1 = t + 2 * capacity, ty2 = t + 3 * capacity, td1 = t + 4 * capacity;
        td2 = t + 5 * capacity, tw = t + 6 * capacity, trank = t + 7 * capacity;
    }
    uint8_t *bucket = sortByRank ? out->bucket.data() : nullptr;
    const GatherContext::Record *rec = ctx.records.data();
    // The tile's box, in float like the filters' own test (a little wider:
    // a record inside a filter must never fail it).
    TileBounds tb{};
    if (bounds) tb = *bounds;
    const float d1lo = float(tb.d1lo), d1hi = float(tb.d1hi), valid = float(tb.validDepth) * (1 - 1e-6f);
    const float lo0 = float(tb.x0lo[0]), hi0 = float(tb.x0hi[0]), lo1 = float(tb.x0lo[1]), hi1 = float(tb.x0hi[1]);
    const float hw0 = float(tb.halfWidth[0]) * (1 + 1e-5f), hw1 = float(tb.halfWidth[1]) * (1 + 1e-5f);
    const float maxRank = bounds ? float(tb.keep) : 1.0f;
    size_t n = 0;
    uint32_t histogram[kRankBuckets] = {0};
    const size_t runCount = out->runs.size();
    const std::array<uint32_t, 2> *runs = out->runs.data();
    constexpr size_t kAhead = 8;
    for (size_t k = 0; k < std::min(kAhead, runCount); ++k) __builtin_prefetch(rec + runs[k][0]);
    for (size_t k = 0; k < runCount; ++k) {
        if (k + kAhead < runCount) {
            const GatherContext::Record *p = rec + runs[k + kAhead][0];
            __builtin_prefetch(p);
            __builtin_prefetch(p + 2);
        }
        for (uint32_t i = runs[k][0]; i < runs[k][1]; ++i) {
            // Written unconditionally, kept by advancing n: about a third
            // pass, too many mispredicted branches otherwise.
            const GatherContext::Record &x = rec[i];
            const float rank = x.rank, v1 = x.v1, v2 = x.v2, y1 = x.y1, y2 = x.y2, d1 = x.d1;
            tv1[n] = v1;
            tv2[n] = v2;
            ty1[n] = y1;
            ty2[n] = y2;
            td1[n] = d1;
            td2[n] = x.d2;
            tw[n] = x.w;
            trank[n] = rank;
            const uint8_t bk = uint8_t(std::min(int(rank * kRankBuckets), kRankBuckets - 1));
            if (sortByRank) bucket[n] = bk;
            bool pass = rank < maxRank;
            if (bounds) {
                // dx = y + v d1 - x0 over the tile's d1 and x0: within the
                // largest half-width somewhere?
                const float a0 = v1 * d1lo, b0 = v1 * d1hi, a1 = v2 * d1lo, b1 = v2 * d1hi;
                pass &= (d1 >= valid) & (y1 + std::max(a0, b0) - lo0 >= -hw0) & (y1 + std::min(a0, b0) - hi0 <= hw0) &
                        (y2 + std::max(a1, b1) - lo1 >= -hw1) & (y2 + std::min(a1, b1) - hi1 <= hw1);
            }
            histogram[bk] += pass;
            n += pass;
        }
    }
    out->size = n;
    out->sorted = sortByRank;
    out->bucketStart[0] = 0;
    for (int k = 0; k < kRankBuckets; ++k) out->bucketStart[k + 1] = out->bucketStart[k] + histogram[k];
    if (!sortByRank) return;
    // Pass 2: counting sort by rank bucket into the buffer.
    uint32_t fill[kRankBuckets];
    std::copy(out->bucketStart, out->bucketStart + kRankBuckets, fill);
    float *v1 = out->v1.data(), *v2 = out->v2.data(), *y1 = out->y1.data(), *y2 = out->y2.data(),
          *d1 = out->d1.data(), *d2 = out->d2.data(), *w = out->w.data(), *rk = out->rank.data();
    for (size_t j = 0; j < n; ++j) {
        const uint32_t o = fill[bucket[j]]++;
        v1[o] = tv1[j];
        v2[o] = tv2[j];
        y1[o] = ty1[j];
        y2[o] = ty2[j];
        d1[o] = td1[j];
        d2[o] = td2[j];
        w[o] = tw[j];
        rk[o] = trank[j];
    }
}

namespace {
// exp(x) for x <= 0 in float, branch-free so the loop around it vectorizes:
// 2^x' with x' = x log2(e) split into an integer and a fractional part, a
// degree-5 polynomial for the latter (relative error about 2e-7).
inline __attribute__((always_inline)) float ExpNonPositive(float x) {
    x = std::max(x, -87.0f);
    const float t = x * 1.44269504f;
    const float fi = std::floor(t), fr = t - fi;
    const float p =
        1.0f + fr * (0.693147182f + fr * (0.240226507f + fr * (0.0555041087f + fr * (0.00961812911f + fr * 0.00133335581f))));
    const int32_t bits = (int32_t(fi) + 127) << 23;
    float scale;
    std::memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

// What the branch-free pass needs of one filter.
struct BlockConstants {
    float d1, x0, x1, sh0, sh1, hw0, hw1, validDepth, a0, a1, r2max, negInv2s2, toCell0, toCell1, blockedBefore, keep;
    float depthLo, depthHi;  // blocked before depthLo: left out; after depthHi: visible
};

// Per candidate of a block: its weight w (zero outside the filter), the
// part wv of it that saw the light, and its cell of the fine partition of
// the light. No branches, so the compiler vectorizes it (one instance per
// light shape and profile keeps the loop free of tests that do not change).
template <bool kDisc, bool kGaussian>
inline __attribute__((always_inline)) void WeightBlock(size_t len, const float *__restrict v1,
                                                       const float *__restrict v2, const float *__restrict y1,
                                                       const float *__restrict y2, const float *__restrict d1,
                                                       const float *__restrict d2,
                                                       const float *__restrict sampleWeight,
                                                       const float *__restrict rank, const BlockConstants &k,
                                                       float *__restrict w, float *__restrict wv,
                                                       int32_t *__restrict cell) {
    const BlockConstants c = k;
    for (size_t j = 0; j < len; ++j) {
        const float dx0 = y1[j] + v1[j] * c.d1 - c.x0, dx1 = y2[j] + v2[j] * c.d1 - c.x1;
        const float yp0 = y1[j] + c.sh0 * dx0, yp1 = y2[j] + c.sh1 * dx1;
        const float rr = yp0 * yp0 + yp1 * yp1;
        // Products of 0/1 factors rather than && or &: no control flow.
        const float onLight =
            kDisc ? float(rr <= c.r2max) : float(std::fabs(yp0) <= c.a0) * float(std::fabs(yp1) <= c.a1);
        // d1 >= validDepth: only rays that observed every occluder depth.
        // rank < keep: the filter's uniform subset (RecordRank).
        // Blocked before the receiver's occluder range: not observed in it.
        const float in = float(std::fabs(dx0) <= c.hw0) * float(std::fabs(dx1) <= c.hw1) *
                         float(d1[j] >= c.validDepth) * float(rank[j] < c.keep) *
                         float((d2[j] < 0.0f) | (d2[j] >= c.depthLo));
        const float profile = kGaussian ? ExpNonPositive(rr * c.negInv2s2) : 1.0f;
        const float weight = sampleWeight[j] * profile * in * onLight;
        w[j] = weight;
        // Unblocked, blocked past the receiver's occluder range (by nothing
        // its own rays meet), or only by the receiver's own surface.
        wv[j] = weight * float((d2[j] < 0.0f) | (d2[j] > c.depthHi) | (d2[j] >= c.blockedBefore));
        const int32_t b0 = std::min(std::max(int32_t((yp0 + c.a0) * c.toCell0), 0), kFineStrata - 1);
        const int32_t b1 = std::min(std::max(int32_t((yp1 + c.a1) * c.toCell1), 0), kFineStrata - 1);
        cell[j] = b1 * kFineStrata + b0;
    }
}

// One entry point per instance, compiled twice: for x86-64-v3 (AVX2 and
// FMA: 8 lanes, 16 registers without spills) and for the baseline; the
// loader picks the one the CPU runs (GCC function multiversioning).
#define SLF_WEIGHT_BLOCK_ARGS                                                                                 \
    size_t len, const float *v1, const float *v2, const float *y1, const float *y2, const float *d1,       \
        const float *d2, const float *sampleWeight, const float *rank, const BlockConstants &k, float *w, float *wv, \
        int32_t *cell
#define SLF_WEIGHT_BLOCK(name, disc, gaussian)                                                                \
    __attribute__((target_clones("arch=x86-64-v3", "default"))) void name(SLF_WEIGHT_BLOCK_ARGS) {           \
        WeightBlock<disc, gaussian>(len, v1, v2, y1, y2, d1, d2, sampleWeight, rank, k, w, wv, cell);      \
    }
SLF_WEIGHT_BLOCK(WeightBlockDiscGaussian, true, true)
SLF_WEIGHT_BLOCK(WeightBlockDiscUniform, true, false)
SLF_WEIGHT_BLOCK(WeightBlockRectGaussian, false, true)
SLF_WEIGHT_BLOCK(WeightBlockRectUniform, false, false)
#undef SLF_WEIGHT_BLOCK

void WeightBlockFor(bool disc, bool gaussian, SLF_WEIGHT_BLOCK_ARGS) {
    auto *fn = disc ? (gaussian ? WeightBlockDiscGaussian : WeightBlockDiscUniform)
                    : (gaussian ? WeightBlockRectGaussian : WeightBlockRectUniform);
    fn(len, v1, v2, y1, y2, d1, d2, sampleWeight, rank, k, w, wv, cell);
}
#undef SLF_WEIGHT_BLOCK_ARGS
}  // namespace

bool EvaluateFilter(const GatherContext &ctx, const CandidateBuffer &c, const FilterQuery &q, double keep,
                    const FilterParams &params, double *V, GatherStats *stats, FilterCells *cells) {
    const Light &L = ctx.db.Header().light;
    const FilterShape &f = q.shape;
    // Float: lateral coordinates are relative to the light's centre, so
    // float keeps about 1e-7 of the scene's size.
    const float d1f = float(q.d1), x00 = float(q.x0[0]), x01 = float(q.x0[1]);
    const float validDepth = float(q.d2max), blockedBefore = float(q.d1 * (1 - q.ownTolerance));
    const float hw0 = float(f.halfWidth[0]), hw1 = float(f.halfWidth[1]);
    const float sh0 = float(f.shear[0]), sh1 = float(f.shear[1]);
    const bool correct = params.coverageCorrection && (sh0 * hw0 > 0 || sh1 * hw1 > 0);
    const bool disc = L.shape == LightShape::Disc, gaussian = L.profile == LightProfile::Gaussian;
    const float a0 = float(L.halfExtent[0]), a1 = float(L.halfExtent[1]), r2max = a0 * a0;
    const float negInv2s2 = gaussian ? float(-1 / (2 * L.sigma * L.sigma)) : 0.0f;
    // Weighted visibility per cell of a 24 x 24 partition of the light's
    // bounding box, merged below into B x B strata (B = 1..4 divides 24) as
    // many as the count supports.
    constexpr int kFine = kFineStrata;
    const float toCell0 = kFine / (2 * a0), toCell1 = kFine / (2 * a1);
    typedef double Double2 __attribute__((vector_size(16)));
    Double2 acc[kFine * kFine] = {};  // per fine cell: sum of w, sum of wv
    uint64_t inside = 0;
    const size_t n = c.Prefix(keep);
    const float *v1 = c.v1.data(), *v2 = c.v2.data(), *y1 = c.y1.data(), *y2 = c.y2.data(), *d1 = c.d1.data(),
                *d2 = c.d2.data(), *sampleWeight = c.w.data(), *rank = c.rank.data();
    // Blocks: a branch-free pass (vectorized) weighs every candidate, zero
    // outside the filter; a scalar pass adds up the few inside.
    constexpr size_t kBlock = 256;
    float wBlock[kBlock], wvBlock[kBlock];
    int32_t cellBlock[kBlock];
    const BlockConstants k{d1f, x00, x01, sh0, sh1, hw0, hw1, validDepth, a0, a1, r2max, negInv2s2,
                           toCell0, toCell1, blockedBefore, float(std::min(keep, 1.0)),
                           // float bounds are the hits' own float depths: a
                           // relative 1e-6 keeps the bounding hits inside.
                           float(q.d2min) * (1 - 1e-6f), float(q.d2max) * (1 + 1e-6f)};
    for (size_t base = 0; base < n; base += kBlock) {
        const size_t len = std::min(kBlock, n - base);
        WeightBlockFor(disc, gaussian, len, v1 + base, v2 + base, y1 + base, y2 + base, d1 + base, d2 + base,
                       sampleWeight + base, rank + base, k, wBlock, wvBlock, cellBlock);
        if (!correct) {
            // Branch-free: adding the zeros costs less than mispredicting
            // which candidates are inside. Both sums of a cell in one
            // 16-byte vector: one load, add and store per candidate.
            for (size_t j = 0; j < len; ++j) acc[cellBlock[j]] += Double2{wBlock[j], wvBlock[j]};
            uint32_t count = 0;  // vectorized apart
            for (size_t j = 0; j < len; ++j) count += wBlock[j] > 0;
            inside += count;
            continue;
        }
        for (size_t j = 0; j < len; ++j) {
            if (!(wBlock[j] > 0)) continue;
            const size_t i = base + j;
            const float dx0 = y1[i] + v1[i] * d1f - x00, dx1 = y2[i] + v2[i] * d1f - x01;
            const double cov = LightCoverage(L, y1[i] + sh0 * dx0, y2[i] + sh1 * dx1, sh0 * hw0, sh1 * hw1);
            if (cov <= 1e-3) continue;  // almost unobservable: skip rather than amplify
            acc[cellBlock[j]] += Double2{wBlock[j] / cov, wvBlock[j] / cov};
            ++inside;
        }
    }
    if (stats) {
        stats->visited += n;
        stats->inside += inside;
    }
    FilterCells local;
    FilterCells *out = cells ? cells : &local;
    for (int i = 0; i < kFine * kFine; ++i) out->w[i] = acc[i][0], out->wv[i] = acc[i][1];
    out->inside = inside;
    if (inside == 0) return false;
    return PostStratify(ctx, *out, params.lightStrata, V);
}

bool PostStratify(const GatherContext &ctx, const FilterCells &cells, int lightStrata, double *V) {
    // Post-stratify over the light: the weighted visibility of each cell of a
    // B x B partition of the light, combined with the cells' light weights.
    // Where samples cover the light unevenly (holes in the receivers, image
    // borders, large shears) this removes the bias toward the covered part.
    constexpr int kFine = kFineStrata;
    if (cells.inside == 0) return false;
    const int B = std::clamp(int(std::sqrt(double(cells.inside) / 8.0)), 1, std::clamp(lightStrata, 1, 4));
    const int per = kFine / B;
    double num = 0, den = 0;
    for (int c1 = 0; c1 < B; ++c1)
        for (int c0 = 0; c0 < B; ++c0) {
            double w = 0, wv = 0;
            for (int j = 0; j < per; ++j)
                for (int i = 0; i < per; ++i) {
                    const int f = (c1 * per + j) * kFine + c0 * per + i;
                    w += cells.w[f];
                    wv += cells.wv[f];
                }
            if (!(w > 0)) continue;
            const double lightWeight = ctx.strata.w[B - 1][c1 * B + c0];
            num += lightWeight * wv / w;
            den += lightWeight;
        }
    if (!(den > 0)) return false;
    // Each stratum's ratio lies in [0, 1] and the light weights are
    // positive, so V does too: no clamp (tests check the range).
    *V = num / den;
    return true;
}

std::vector<DepthLayer> SplitDepthLayers(double d1, const std::vector<DepthBoundsMap::Interval> &intervals,
                                         int maxLayers, double minGap) {
    std::vector<DepthLayer> layers;
    if (intervals.empty()) return layers;
    auto s = [d1](double d2) { return d2 / (d1 - d2); };
    const double range = s(intervals.back().hi) - s(intervals.front().lo);
    // The gaps wide enough, widest first, up to maxLayers - 1 of them.
    std::vector<std::pair<double, size_t>> gaps;  // (width, index of the interval after it)
    for (size_t i = 1; i < intervals.size(); ++i) {
        const double g = s(intervals[i].lo) - s(intervals[i - 1].hi);
        if (g >= minGap * range && g > 0) gaps.push_back({g, i});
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
    return layers;
}

namespace {
// Sums of 2 x 2 cells: fine is side x side, coarse (side / 2) squared.
inline void Pool2x2(const double *fine, int side, double *coarse) {
    const int half = side / 2;
    for (int c1 = 0; c1 < half; ++c1)
        for (int c0 = 0; c0 < half; ++c0) {
            const double *f = fine + 2 * c1 * side + 2 * c0;
            coarse[c1 * half + c0] = f[0] + f[1] + f[side] + f[side + 1];
        }
}
// A level's (w, wv) choice (side x side cells): a cell's own sums where they
// hold enough weight, else its parent's choice (parent: (side / 2) squared).
// Pairs, not ratios: the product over layers takes one division per fine
// cell at the end.
inline void Refine(const double *w, const double *wv, const double *parentW, const double *parentV, int side,
                   double enough, double *W, double *Wv) {
    const int half = side / 2;
    double rowW[kFineStrata], rowV[kFineStrata];  // the parents of a row, one per cell
    for (int c1 = 0; c1 < side; ++c1) {
        const double *pw = parentW + (c1 / 2) * half, *pv = parentV + (c1 / 2) * half;
        for (int c0 = 0; c0 < side; ++c0) rowW[c0] = pw[c0 / 2], rowV[c0] = pv[c0 / 2];
        const double *ow = w + c1 * side, *ov = wv + c1 * side;
        double *tw = W + c1 * side, *tv = Wv + c1 * side;
        for (int c0 = 0; c0 < side; ++c0) {  // arithmetic, not branches: vectorized
            const double own = double(ow[c0] >= enough);
            tw[c0] = own * ow[c0] + (1 - own) * rowW[c0];
            tv[c0] = own * ov[c0] + (1 - own) * rowV[c0];
        }
    }
}
}  // namespace

bool CombineLayers(const GatherContext &ctx, const FilterCells *layers, int count, double minPerCell, double *V) {
    constexpr int kFine = kFineStrata;
    // Nested partitions of the light: 24 x 24 (the fine cells), 12 x 12,
    // 6 x 6, 3 x 3, the whole light. A fine cell takes each layer's
    // transmittance from the finest cell around it holding at least
    // minPerCell samples (counted as weight over the layer's mean weight).
    static_assert(kFine == 24, "the nested partitions halve 24 three times");
    if (count <= 0 || count > 8) return false;
    // Per fine cell, the products over layers of the chosen sums: V's
    // product of ratios is productV / productW.
    double productW[kFine * kFine], productV[kFine * kFine];
    std::fill(productW, productW + kFine * kFine, 1.0);
    std::fill(productV, productV + kFine * kFine, 1.0);
    for (int l = 0; l < count; ++l) {
        const FilterCells &c = layers[l];
        if (c.inside == 0) return false;
        // Each level's sums (w, wv) from the finer level's 2 x 2 (3 x 3 for
        // the whole light).
        double w12[144], v12[144], w6[36], v6[36], w3[9], v3[9];
        Pool2x2(c.w, 24, w12);
        Pool2x2(c.wv, 24, v12);
        Pool2x2(w12, 12, w6);
        Pool2x2(v12, 12, v6);
        Pool2x2(w6, 6, w3);
        Pool2x2(v6, 6, v3);
        double w1 = 0, v1 = 0;
        for (int i = 0; i < 9; ++i) w1 += w3[i], v1 += v3[i];
        if (!(w1 > 0)) return false;
        const double enough = minPerCell * w1 / double(c.inside);
        // Each level's sums, its own where they hold enough samples, else
        // its parent's.
        double W3[9], V3[9], W6[36], V6[36], W12[144], V12[144], W24[576], V24[576];
        for (int i = 0; i < 9; ++i) {
            const bool own = w3[i] >= enough;
            W3[i] = own ? w3[i] : w1;
            V3[i] = own ? v3[i] : v1;
        }
        Refine(w6, v6, W3, V3, 6, enough, W6, V6);
        Refine(w12, v12, W6, V6, 12, enough, W12, V12);
        Refine(c.w, c.wv, W12, V12, 24, enough, W24, V24);
        for (int f = 0; f < kFine * kFine; ++f) productW[f] *= W24[f], productV[f] *= V24[f];
    }
    double num = 0, den = 0;
    for (int f = 0; f < kFine * kFine; ++f) {  // cells off the light weigh 0
        const double lightWeight = ctx.strata.fine[f];
        num += lightWeight * productV[f] / productW[f];
        den += lightWeight;
    }
    if (!(den > 0)) return false;
    *V = num / den;  // products of ratios in [0, 1]: in [0, 1]
    return true;
}

bool GatherFiltered(const GatherContext &ctx, const double x0[2], double d1, double ownTolerance, double d2min,
                    double d2max,
                    const FilterShape &shape, const FilterParams &params, double *V, GatherStats *stats) {
    FilterQuery q;
    q.x0[0] = x0[0];
    q.x0[1] = x0[1];
    q.d1 = d1;
    q.ownTolerance = ownTolerance;
    q.d2min = d2min;
    q.d2max = d2max;
    q.shape = shape;
    CandidateBuffer c;
    CollectCandidates(ctx, ComputeVisitRanges(ctx, q), nullptr, &c);
    return EvaluateFilter(ctx, c, q, 1.0, params, V, stats);
}

}  // namespace slf
