// The ray database: samples in 4D light-field coordinates, indexed by a 4D
// grid (light cells over (y1, y2), each holding a grid over (v1, v2)), with
// the global occluder depth bounds (formats/RAYDB.md). One light cell is the
// paper's 2D grid over (v1, v2).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "light.h"
#include "samples.h"

namespace slf {

constexpr uint8_t kRayDbMagic[8] = {0x89, 'S', 'L', 'F', 'D', '\r', '\n', 0x1a};
constexpr uint16_t kRayDbVersionMajor = 1;
constexpr uint16_t kRayDbVersionMinor = 0;
constexpr uint32_t kRayDbHeaderSize = 288;
constexpr uint32_t kRayDbRecordSize = 24;
constexpr uint32_t kRayDbMaxGridSide = 1 << 14;
constexpr uint32_t kRayDbMaxLightCells = 64;
constexpr uint64_t kRayDbMaxCells = uint64_t(1) << 28;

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
    uint32_t gridN1 = 1, gridN2 = 1;    // cells over v1, v2 within each light cell
    uint32_t lightN1 = 1, lightN2 = 1;  // cells over y1, y2 (the light's bounding box)
    double v1min = 0, v1max = 1, v2min = 0, v2max = 1;
    // Records [0, indexedCount) are in the grid; the rest are kept only for
    // their own pixel's Monte Carlo estimate (extra near-field rays).
    uint64_t indexedCount = 0;

    uint64_t CellCount() const { return uint64_t(gridN1) * gridN2 * lightN1 * lightN2; }
    // Index of cell (v1 cell, v2 cell) in light cell (l1, l2): v1 fastest, so
    // a run of v1 cells is contiguous in the record array.
    uint64_t Cell(uint32_t c1, uint32_t c2, uint32_t l1, uint32_t l2) const {
        return ((uint64_t(l2) * lightN1 + l1) * gridN2 + c2) * gridN1 + c1;
    }
};

// The content builddb computes, in memory.
struct RayDbContent {
    RayDbHeader header;
    std::vector<RayRecord> records;     // indexed ones sorted by grid cell, then own-only ones
    std::vector<uint64_t> cellStart;    // CellCount() + 1 record offsets
    std::vector<uint64_t> pixelStart;   // width * height + 1 offsets into ownIndex
    std::vector<uint32_t> ownIndex;     // record indices, grouped by casting pixel
};

std::vector<uint8_t> EncodeRayDatabase(const RayDbContent &db);
void WriteRayDatabase(const std::string &path, const RayDbContent &db);

// A loaded, validated database: a view over a mapped file (or a buffer).
class RayDatabase {
  public:
    static std::unique_ptr<RayDatabase> Load(const std::string &path);
    // Validates an in-memory encoding (tests, fuzzing); keeps its own copy.
    static std::unique_ptr<RayDatabase> FromBytes(std::vector<uint8_t> bytes, const std::string &name);

    const RayDbHeader &Header() const { return header_; }
    const RayRecord *Records() const { return records_; }
    uint64_t CellBegin(uint64_t cell) const { return cellStart_[cell]; }
    uint64_t CellEnd(uint64_t cell) const { return cellStart_[cell + 1]; }
    // Record indices of the rays cast by one pixel's own receiver.
    const uint32_t *OwnBegin(uint32_t pixel) const { return ownIndex_ + pixelStart_[pixel]; }
    const uint32_t *OwnEnd(uint32_t pixel) const { return ownIndex_ + pixelStart_[pixel + 1]; }
    uint64_t FileSize() const { return size_; }

  private:
    RayDatabase() = default;
    void Parse(const uint8_t *data, uint64_t size, const std::string &name);
    std::unique_ptr<MappedFile> file_;
    std::vector<uint8_t> bytes_;
    RayDbHeader header_;
    uint64_t size_ = 0;
    const RayRecord *records_ = nullptr;
    const uint64_t *cellStart_ = nullptr, *pixelStart_ = nullptr;
    const uint32_t *ownIndex_ = nullptr;
};

// Grid cell of a v coordinate, clamped to the grid.
inline uint32_t GridCell(double v, double vmin, double vmax, uint32_t n) {
    double t = (v - vmin) / (vmax - vmin) * n;
    if (!(t > 0)) return 0;  // also catches NaN
    if (t >= n) return n - 1;
    return uint32_t(t);
}

}  // namespace slf
