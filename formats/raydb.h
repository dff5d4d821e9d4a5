// The ray database: samples in 4D light-field coordinates with the global
// occluder depth bounds and each pixel's own rays (formats/RAYDB.md). It has
// no spatial index: reconstruct builds the one its filters need.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "light.h"
#include "samples.h"

namespace slf {

constexpr uint8_t kRayDbMagic[8] = {0x89, 'S', 'L', 'F', 'D', '\r', '\n', 0x1a};
constexpr uint16_t kRayDbVersionMajor = 2;
constexpr uint16_t kRayDbVersionMinor = 1;
constexpr uint32_t kRayDbHeaderSize = 232;
constexpr uint32_t kRayDbRecordSize = 24;
// Header flag (RAYDB.md 2): an own-ray tally section follows the own index.
constexpr uint32_t kRayDbFlagTallies = 1;

struct RayRecord {
    float v1, v2;  // (x - y) / d1 per light axis
    float y1, y2;  // light point
    float d2;      // depth of the blocking hit nearest the light, or -1
    float d1;      // depth of the receiver that cast the ray (what it tested)
};
static_assert(sizeof(RayRecord) == kRayDbRecordSize, "RayRecord must be packed");

struct RayDbHeader {
    uint32_t width = 0, height = 0;
    uint64_t count = 0;
    Light light;
    // Global bounds over all occluded samples; both -1 if none is occluded.
    double d2min = -1, d2max = -1;
    // Records [0, indexedCount) are each pixel's first rays, the ones every
    // filter gathers; the rest are kept only for their own pixel's Monte
    // Carlo estimate (extra near-field rays).
    uint64_t indexedCount = 0;
};

// The content builddb computes, in memory.
struct RayDbContent {
    RayDbHeader header;
    std::vector<RayRecord> records;     // indexed ones, then own-only ones
    std::vector<uint64_t> pixelStart;   // width * height + 1 offsets into ownIndex
    std::vector<uint32_t> ownIndex;     // record indices, grouped by casting pixel
    std::vector<OwnTally> tallies;      // the sample file's, ascending pixel
};

// The database file's bytes (RAYDB.md), in memory; written to path ("-":
// stdout) atomically, section by section from db's arrays, returning the
// file's size.
std::vector<uint8_t> EncodeRayDatabase(const RayDbContent &db);
uint64_t WriteRayDatabase(const std::string &path, const RayDbContent &db);

// A loaded, validated database: a view over a mapped file (or a buffer).
class RayDatabase {
  public:
    static std::unique_ptr<RayDatabase> Load(const std::string &path);
    // Validates an in-memory encoding (tests, fuzzing); keeps its own copy.
    static std::unique_ptr<RayDatabase> FromBytes(std::vector<uint8_t> bytes, const std::string &name);

    const RayDbHeader &Header() const { return header_; }
    const RayRecord *Records() const { return records_; }
    // Record indices of the rays cast by one pixel's own receiver.
    const uint32_t *OwnBegin(uint32_t pixel) const { return ownIndex_ + pixelStart_[pixel]; }
    const uint32_t *OwnEnd(uint32_t pixel) const { return ownIndex_ + pixelStart_[pixel + 1]; }
    // The pixel's tally of own-only rays not stored as records, or null.
    const OwnTally *Tally(uint32_t pixel) const;
    uint64_t TallyCount() const { return tallyCount_; }
    const OwnTally *Tallies() const { return tallies_; }
    uint64_t FileSize() const { return size_; }

  private:
    RayDatabase() = default;
    void Parse(const uint8_t *data, uint64_t size, const std::string &name);
    std::unique_ptr<MappedFile> file_;
    std::vector<uint8_t> bytes_;
    RayDbHeader header_;
    uint64_t size_ = 0;
    const RayRecord *records_ = nullptr;
    const uint64_t *pixelStart_ = nullptr;
    const uint32_t *ownIndex_ = nullptr;
    const OwnTally *tallies_ = nullptr;
    uint64_t tallyCount_ = 0;
};

}  // namespace slf
