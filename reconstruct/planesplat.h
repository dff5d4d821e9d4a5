// The estimator of thin-layer filters from summed-area tables
// (issue 10: "sums over boxes in the filter's sheared frame"; one table per
// plane depth many filters share).
//
// A filter whose box is at its cap (or covers the whole light) restricts
// nothing but which of its candidates lie in which cell of the light: a
// sample counts in light cell C of a receiver at (x0, d1) when the ray from
// C's point y' to the receiver crosses the sample's ray at the filter's
// plane depth D = s d1 / (1 + s) (s its shear: y' = y + s dx). The crossing
// is the sample's lateral position at depth D, m = y + v D, and the ray from
// y' reaches depth D at m' = y' (1 - D / d1) + x0 D / d1: so the samples in
// light cell C are the samples whose m lies in C's image under that map, a
// box. Filters at (nearly) the same D read their 24 x 24 light cells' sums
// from one table of the samples' m, built once: the cost per filter is 625
// table lookups, whatever the rays per pixel or the filter's width, where
// EvaluateFilter weighs every candidate for every filter. A table holds
// every record of the database for a plane many filters share, built at
// load (BuildGlobalPlaneSplat).
#pragma once

#include <vector>

#include "estimator.h"
#include "filtershape.h"
#include "gatherindex.h"

namespace slf {

// Table cells per light cell of the fine partition, per axis: each sample is
// spread over its table cell (bilinear lookups), so its light coordinate is
// blurred by at most half a fine cell at 2.
constexpr int kSplatSubcells = 2;

// The plane depth of a filter: where its shear's rays meet.
double SplatPlaneDepth(const FilterQuery &q);

// Whether a filter may be evaluated from a table: sheared on both axes, its
// box at the cap (maxRadius footprints), and its layer thin: the theory's
// own width (eq. 9) holds every direction on the light (2 a / s), so a
// table, which keeps every direction through its plane, drops nothing the
// theory asks for. A box narrowed by the wedge, or by the
// light's image (a receiver close to its occluders), holds few candidates:
// those filters weigh them (EvaluateFilter). Measured on a flatland of 40
// segments in a thick band (tests: ErrorFallsWithRaysAtDefaults): tables
// for every filter at its cap were 1-14% worse than the gather.
bool SplatEligible(const FilterQuery &q, const double footprint[2], double maxRadiusPixels, const Light &light);

// The summed-area table of one plane depth.
struct PlaneSplat {
    double D = 0;
    double origin[2] = {0, 0}, cell[2] = {1, 1};
    uint32_t n[2] = {0, 0};
    // Inclusive prefix sums over (n[0] + 1) x (n[1] + 1) corners, two
    // values each: weight, visible weight.
    std::vector<double> sat;
    double meanWeight = 1;  // of the samples in the table: their count is weight / meanWeight
    std::vector<double> hist;  // scratch
    double profile[kFineStrata * kFineStrata];  // fine cells' light weight, max 1
    uint64_t splatted = 0;  // records in the table
};

// A plane shared by the filters of many tiles: its depth, the layer bounds
// of its filters, and the receiver depth its table's cells are sized for.
struct PlaneKey {
    double D = 0, d2min = 0, d2max = 0, d1 = 1;
};
// The largest table over the whole database (cells); a plane needing more
// gets coarser cells.
constexpr uint64_t kGlobalSplatMaxCells = uint64_t(1) << 23;

// The table of a plane from every record of the database valid for its
// filters (receiver beyond d2max; blocked before d2min: left out; past
// d2max: visible), with no tile's box: the filters of thin layers at their
// cap restrict no direction the theory asks for (SplatEligible). Built
// once, it serves every filter whose plane and bounds match the key
// (MatchesPlane): the cost of a filter is then its 625 lookups, whatever
// the rays per pixel, and no tile collects candidates for it.
void BuildGlobalPlaneSplat(const GatherContext &ctx, const PlaneKey &key, PlaneSplat *out);
// Whether a filter's plane depth lies within tolerance times its receiver
// depth of the key's, and its layer inside the key's (within as much).
bool MatchesPlane(const FilterQuery &q, const PlaneKey &key, double tolerance);

// One filter's sums per cell of the fine light partition (weights scaled by
// the cells' light profile, as EvaluateFilter's samples are), from a table
// built for it.
void EvaluatePlaneSplat(const GatherContext &ctx, const PlaneSplat &s, const FilterQuery &q, FilterCells *cells);

// A filter's plane matches a table's within this fraction of its receiver
// depth: the plane's error moves a light cell's image by about its light
// coordinate times the error over d1, under a tenth of a cell.
constexpr double kPlaneTolerance = 0.004;
// A plane gets a table over the whole database when this many hinted
// filters (each one of about `step` squared pixels) share it, and its
// layer is thin (PlaneMaxThickness).
constexpr size_t kPlaneMinHints = 4;
// The thickest layer a table serves, as a fraction of the receiver depth,
// at n indexed rays per pixel: 0.02 / n. A table takes every direction
// through its plane (a filter's box restricts them: the gather), so a layer
// of some depth puts each sample in a light cell off by its depth times its
// direction's difference: a bias that does not fall with the rays, traded
// for the noise of the gather's fewer samples, which does. Measured on
// grids at 512x512 (bars 0.01 d1 deep), table against gather: 1 spp
// 0.01090 / 0.01137, 2 spp 0.00820 / 0.00824, 4 spp 0.00646 / 0.00615,
// 16 spp 0.00522 / 0.00397; a plane without depth (tests/analytic) keeps
// its table at any count (16 spp: 0.0025 against the exact V).
double PlaneMaxThickness(double raysPerPixel);
// The most cells all planes' tables may hold together (float pairs: 8 bytes
// a cell).
constexpr uint64_t kGlobalPlanesMaxCells = uint64_t(1) << 25;

// The plane tables of a database: keys[i] is planes[i]'s.
struct PlaneTables {
    std::vector<PlaneKey> keys;
    std::vector<PlaneSplat> planes;
    // The table a filter reads (MatchesPlane), or -1.
    int32_t Find(const FilterQuery &q) const {
        for (size_t p = 0; p < keys.size(); ++p)
            if (MatchesPlane(q, keys[p], kPlaneTolerance)) return int32_t(p);
        return -1;
    }
};

// The planes the hinted filters share, each with a table over the whole
// database: runs of the hints by plane depth, merged where their layers
// overlap. A plane's layer is the union of its hints' layers: a sample
// blocked anywhere in it was blocked by the layer (a filter's own bounds
// are those of the few hits in its frustum; a table classifying by one
// filter's bounds left out the layer's hits just beyond them, as if blocked
// before it). Only layers at most maxThickness times their receiver depth
// thick get a table (PlaneMaxThickness).
void BuildPlaneTables(const GatherContext &gather, std::vector<PlaneKey> hints, double maxThickness,
                      PlaneTables *out);

}  // namespace slf
