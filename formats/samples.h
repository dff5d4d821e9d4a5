// The sample file: sparse shadow rays from any renderer (formats/SAMPLES.md).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "light.h"

namespace slf {

constexpr uint8_t kSampleMagic[8] = {0x89, 'S', 'L', 'F', 'S', '\r', '\n', 0x1a};
constexpr uint16_t kSampleVersionMajor = 1;
constexpr uint16_t kSampleVersionMinor = 1;
constexpr uint32_t kSampleHeaderSize = 176;
constexpr uint32_t kSampleRecordSize = 28;
constexpr uint32_t kOwnTallySize = 20;
constexpr uint32_t kMaxTallyRays = 1u << 24;  // rays in one tally
// Header flag (SAMPLES.md 2.1): an own-ray tally section follows the records.
constexpr uint32_t kSampleFlagTallies = 1;

// Writers store d2 = -1 for a ray that reached the light unblocked.
constexpr float kUnoccluded = -1.0f;

// A ray "blocked" at its receiver's own depth d1 (or past it, within the
// readers' slack) reached the receiver: the hit is the receiver's own
// surface, no occluder (SAMPLES.md section 4). A writer that writes d2 = d1
// for an unblocked ray gets the same image as one that writes -1. Exact: a
// hit even slightly before d1 can be a real surface (coincident geometry),
// and bin/sample's own rays meet such surfaces 3e-6 d1 before a receiver.
inline bool ReachedReceiver(float d2, float d1) { return d2 >= d1; }
// Whether d2 is a hit on an occluder: blocked, before the receiver.
inline bool IsOccluderHit(float d2, float d1) { return d2 >= 0 && !ReachedReceiver(d2, d1); }

struct SampleRecord {
    uint32_t pixel;  // y * width + x of the pixel whose receiver cast the ray
    float x1, x2;    // receiver lateral position in the light frame
    float d1;        // receiver depth from the light, > 0
    float y1, y2;    // where the ray left the light, inside the light shape
    float d2;        // depth of the blocking hit nearest the LIGHT, or -1
};

// Own-only rays of one pixel counted instead of recorded one by one
// (SAMPLES.md section 2.6): a pixel's Monte Carlo estimate needs only
// whether each ray reached the receiver and the light's profile at its
// light point, not where it was blocked. Never gathered by filters.
struct OwnTally {
    uint32_t pixel;       // y * width + x
    uint32_t rays;        // >= 1
    uint32_t visibleRays;  // of them, those that reached the receiver
    float weight;         // sum of the light profile at the rays' light points
    float visibleWeight;  // the same over the rays that reached the receiver
};

struct SampleFileHeader {
    uint32_t width = 0, height = 0;
    uint64_t count = 0;
    uint32_t flags = 0;  // kSampleFlagTallies; set by the writer from its tallies
    Light light;
};

struct SampleFile {
    SampleFileHeader header;
    std::vector<SampleRecord> records;
    std::vector<OwnTally> tallies;  // ascending pixel, at most one per pixel
};

// Empty if the record is valid for the header, else what is wrong.
std::string CheckSampleRecord(const SampleRecord &r, const SampleFileHeader &h);
// The same for a tally of a width x height image; previousPixel: the one
// before it, or -1.
std::string CheckOwnTally(const OwnTally &t, uint32_t width, uint32_t height, int64_t previousPixel);
// The first of n tallies that breaks a rule (its index in *bad and what is
// wrong), or empty: every writer and reader checks a whole array so.
std::string CheckOwnTallies(const OwnTally *t, uint64_t n, uint32_t width, uint32_t height, uint64_t *bad);

std::vector<uint8_t> EncodeSampleHeader(const SampleFileHeader &h);
// Writes the whole file atomically (path "-" = stdout). header.count is set
// from records; the tally section and its flag are written only where there
// are tallies (a file without is a version 1.0 file).
void WriteSampleFile(const std::string &path, SampleFileHeader header, const std::vector<SampleRecord> &records,
                     const std::vector<OwnTally> &tallies = {});
// Writes into an open output without committing it.
void WriteSampleFile(OutputFile &out, SampleFileHeader header, const std::vector<SampleRecord> &records,
                     const std::vector<OwnTally> &tallies = {});
// The same with the records in pieces, written one after another as one
// array (a tracer's rows: no copy of them all into one vector, which cost
// sample a fifth of its time outside tracing at 1024x1024, 1 spp).
void WriteSampleFile(OutputFile &out, SampleFileHeader header, const std::vector<std::vector<SampleRecord>> &pieces,
                     const std::vector<OwnTally> &tallies = {});
// Reads and validates the whole file (path "-" = stdin); never allocates more
// than the data present.
SampleFile ReadSampleFile(const std::string &path);

}  // namespace slf
