// Where the sample records (or a ray database) meet the receivers G-buffer:
// checks that the rays were cast by the receivers at their pixels, in the
// light frame both files declare, with footprints in world units and
// occluder depths measured from the light (formats/SAMPLES.md section 10,
// "Mistakes writers make"). Each file is valid on its own; these are the
// mistakes only the pair shows. reconstruct refuses a pair that fails
// (CheckPair); bin/slf-check prints every finding.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "exr.h"
#include "light.h"
#include "samples.h"

namespace slf {

// The records being checked, one at a time: record k (a SampleRecord, its
// pixel included), k < count.
struct RecordSource {
    uint64_t count = 0;
    std::function<SampleRecord(uint64_t)> get;
    std::string name;  // the file, for messages
};
RecordSource RecordsOf(const SampleFile &file, const std::string &name);
class RayDatabase;
// A database's records with their casting pixels (from its own lists):
// x = y + v d1.
RecordSource RecordsOf(const RayDatabase &db, const std::string &name);

struct Finding {
    bool error = false;  // false: a warning or a note (slf-check prints it)
    std::string check;   // short name: "positions", "footprint", "hits", ...
    std::string text;    // complete sentence(s), naming files and values
};

// Tolerance of a record's receiver against the pixel's P (SAMPLES.md 2.3):
// float rounding of both (P is f32 world coordinates, the records f32 in the
// light frame) plus 1e-5 of the distance to the light's centre and 1% of the
// footprint.
double ReceiverTolerance(const Light &light, Vec3 P, const float footprint[2]);

// Every record's receiver (x1, x2, d1) against the pixel's P in the light
// frame; the pixel must have a receiver (A = 1). One error for the first
// record that disagrees, naming it, its pixel, both values, the count of
// such records, and the likely mistake (pixel rows counted from the
// bottom, a mirrored or rotated frame, d1 as the distance to the light's
// centre) where one explains it.
std::vector<Finding> CheckRecordPositions(const RecordSource &records, const Receivers &rc,
                                          const std::string &rcName);

// The footprints against the spacing of neighbouring receivers of one
// surface (RECEIVERS.md section 2): the median over such pixels of
// footprint / (|dP/dx . e| + |dP/dy . e|) per axis must lie in
// [kFootprintRatioMin, kFootprintRatioMax] (bin/sample's: 1.000 on every
// scene of the report). Needs kFootprintMinPixels such pixels, else a note.
constexpr double kFootprintRatioMin = 0.5, kFootprintRatioMax = 2.0;
constexpr uint64_t kFootprintMinPixels = 16;
std::vector<Finding> CheckFootprints(const Receivers &rc, const std::string &rcName);

// Occluder hits against the rays that cross them: a ray passing within
// kCrossingRadius footprints (of the hit's receiver) of another ray's hit,
// at the hit's depth, must be blocked there or before (d2 at most the
// hit's depth plus kCrossingDepthSlack radii). With d2 measured from the
// receiver, or hits otherwise misplaced, most crossing rays pass freely.
// An error when more than kCrossingMaxViolations of at least
// kCrossingMinPairs crossings pass freely. Measured on bin/sample's files
// (512x512, 1 spp) 2.6-15.1% pass freely, tests/outside/writer.py 10.4%;
// with d2 measured from the receiver, 44-54% and 94%.
constexpr double kCrossingRadius = 0.1, kCrossingDepthSlack = 4;
constexpr double kCrossingMaxViolations = 0.3;
constexpr uint64_t kCrossingMinPairs = 200;
std::vector<Finding> CheckHitConsistency(const RecordSource &records, const Receivers &rc);

// How the light points of neighbouring pixels' first rays spread over the
// light (a note; a warning where pixels share points): bin/reconstruct's
// filters average neighbours' rays, so a writer that gives every pixel the
// same light points gets their error in every pixel.
std::vector<Finding> CheckStratification(const RecordSource &records, const Receivers &rc);

// What reconstruct checks before it reconstructs: CheckRecordPositions,
// CheckFootprints, CheckHitConsistency. Throws slf::Error with the first
// error.
void CheckPair(const RecordSource &records, const Receivers &rc, const std::string &rcName);

}  // namespace slf
