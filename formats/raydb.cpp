#include "raydb.h"

#include <cmath>

namespace slf {

namespace {
uint64_t Align64(uint64_t x) { return (x + 63) & ~uint64_t(63); }

struct Sections {
    uint64_t cells, records, pixels, own, fileSize;
};

// Section placement follows from the counts alone (RAYDB.md, "Sections").
bool PlaceSections(uint64_t cellCount, uint64_t recordCount, uint64_t pixelCount, Sections *s) {
    uint64_t bytes, end;
    s->cells = Align64(kRayDbHeaderSize);
    if (MulOverflows(cellCount + 1, 8, &bytes) || AddOverflows(s->cells, bytes, &end)) return false;
    s->records = Align64(end);
    if (MulOverflows(recordCount, kRayDbRecordSize, &bytes) || AddOverflows(s->records, bytes, &end)) return false;
    s->pixels = Align64(end);
    if (MulOverflows(pixelCount + 1, 8, &bytes) || AddOverflows(s->pixels, bytes, &end)) return false;
    s->own = Align64(end);
    if (MulOverflows(recordCount, 4, &bytes) || AddOverflows(s->own, bytes, &end)) return false;
    s->fileSize = end;
    return end < (uint64_t(1) << 62);
}
}  // namespace

std::vector<uint8_t> EncodeRayDatabase(const RayDbContent &db) {
    const RayDbHeader &h = db.header;
    const uint64_t cells = h.CellCount(), pixels = uint64_t(h.width) * h.height;
    if (db.records.size() != h.count || h.indexedCount > h.count || db.cellStart.size() != cells + 1 ||
        db.cellStart.back() != h.indexedCount || db.pixelStart.size() != pixels + 1 ||
        db.ownIndex.size() != h.count)
        Fail("internal: ray database sections do not match the header counts");
    Sections s;
    if (!PlaceSections(cells, h.count, pixels, &s)) Fail("ray database too large");
    ByteWriter w;
    w.Bytes(kRayDbMagic, 8);
    w.U16(kRayDbVersionMajor);
    w.U16(kRayDbVersionMinor);
    w.U32(kRayDbHeaderSize);
    w.U32(h.width);
    w.U32(h.height);
    w.U64(h.count);
    w.U32(kRayDbRecordSize);
    w.U32(0);
    WriteLightBlock(w, h.light);
    w.F64(h.d2min);
    w.F64(h.d2max);
    w.U32(h.gridN1);
    w.U32(h.gridN2);
    w.U32(h.lightN1);
    w.U32(h.lightN2);
    w.F64(h.v1min);
    w.F64(h.v1max);
    w.F64(h.v2min);
    w.F64(h.v2max);
    w.U64(s.cells);
    w.U64(s.records);
    w.U64(s.pixels);
    w.U64(s.own);
    w.U64(s.fileSize);
    w.U64(h.indexedCount);
    if (w.bytes.size() != kRayDbHeaderSize) Fail("internal: ray database header is %zu bytes", w.bytes.size());
    w.bytes.reserve(s.fileSize);
    w.PadTo(s.cells);
    for (uint64_t c : db.cellStart) w.U64(c);
    w.PadTo(s.records);
    w.Bytes(db.records.data(), db.records.size() * sizeof(RayRecord));
    w.PadTo(s.pixels);
    for (uint64_t p : db.pixelStart) w.U64(p);
    w.PadTo(s.own);
    w.Bytes(db.ownIndex.data(), db.ownIndex.size() * 4);
    if (w.bytes.size() != s.fileSize) Fail("internal: ray database size mismatch");
    return w.bytes;
}

void WriteRayDatabase(const std::string &path, const RayDbContent &db) {
    std::vector<uint8_t> bytes = EncodeRayDatabase(db);
    OutputFile out(path);
    out.Write(bytes.data(), bytes.size());
    out.Commit();
}

std::unique_ptr<RayDatabase> RayDatabase::Load(const std::string &path) {
    std::unique_ptr<RayDatabase> db(new RayDatabase);
    db->file_ = std::make_unique<MappedFile>(path);
    db->Parse(db->file_->Data(), db->file_->Size(), db->file_->Name());
    return db;
}

std::unique_ptr<RayDatabase> RayDatabase::FromBytes(std::vector<uint8_t> bytes, const std::string &name) {
    std::unique_ptr<RayDatabase> db(new RayDatabase);
    db->bytes_ = std::move(bytes);
    db->Parse(db->bytes_.data(), db->bytes_.size(), name);
    return db;
}

void RayDatabase::Parse(const uint8_t *data, uint64_t size, const std::string &name) {
    size_ = size;
    ByteReader r(data, size, name);
    CheckPreamble(r, size, kRayDbMagic, "a ray database", kRayDbVersionMajor, kRayDbHeaderSize);
    RayDbHeader &h = header_;
    ReadImageSize(r, &h.width, &h.height);
    h.count = r.U64();
    if (h.count >= (uint64_t(1) << 32))
        r.FailAt(24, StringPrintf("sample count %llu exceeds the format limit 2^32 - 1", (unsigned long long)h.count));
    uint32_t recordSize = r.U32();
    if (recordSize != kRayDbRecordSize)
        r.FailAt(32, StringPrintf("record size %u; version 1 records are %u bytes", recordSize, kRayDbRecordSize));
    uint32_t flags = r.U32();
    if (flags != 0) r.FailAt(36, StringPrintf("reserved flags 0x%x must be zero", flags));
    h.light = ReadLightBlock(r);
    h.d2min = r.F64();
    h.d2max = r.F64();
    bool noOccluder = h.d2min == -1 && h.d2max == -1;
    if (!noOccluder && !(std::isfinite(h.d2min) && std::isfinite(h.d2max) && h.d2min >= 0 && h.d2max >= h.d2min))
        r.FailAt(176, StringPrintf("depth bounds [%g, %g] invalid (need 0 <= d2min <= d2max, or both -1)", h.d2min,
                                   h.d2max));
    h.gridN1 = r.U32();
    h.gridN2 = r.U32();
    if (h.gridN1 == 0 || h.gridN2 == 0 || h.gridN1 > kRayDbMaxGridSide || h.gridN2 > kRayDbMaxGridSide)
        r.FailAt(192, StringPrintf("grid size %ux%u out of range (1..%u per side)", h.gridN1, h.gridN2,
                                   kRayDbMaxGridSide));
    h.lightN1 = r.U32();
    h.lightN2 = r.U32();
    if (h.lightN1 == 0 || h.lightN2 == 0 || h.lightN1 > kRayDbMaxLightCells || h.lightN2 > kRayDbMaxLightCells)
        r.FailAt(200, StringPrintf("light cells %ux%u out of range (1..%u per side)", h.lightN1, h.lightN2,
                                   kRayDbMaxLightCells));
    if (h.CellCount() > kRayDbMaxCells)
        r.FailAt(192, StringPrintf("%llu grid cells exceed the limit %llu", (unsigned long long)h.CellCount(),
                                   (unsigned long long)kRayDbMaxCells));
    h.v1min = r.F64();
    h.v1max = r.F64();
    h.v2min = r.F64();
    h.v2max = r.F64();
    if (!(std::isfinite(h.v1min) && std::isfinite(h.v1max) && h.v1max > h.v1min && std::isfinite(h.v2min) &&
          std::isfinite(h.v2max) && h.v2max > h.v2min))
        r.FailAt(208, "grid bounds must be finite with max > min");
    const uint64_t cells = h.CellCount(), pixels = uint64_t(h.width) * h.height;
    Sections s;
    if (!PlaceSections(cells, h.count, pixels, &s))
        r.FailAt(24, "header counts describe an impossibly large file");
    uint64_t stored[5];
    for (uint64_t &v : stored) v = r.U64();
    const uint64_t expect[5] = {s.cells, s.records, s.pixels, s.own, s.fileSize};
    static const char *what[5] = {"cell table offset", "records offset", "pixel table offset", "own-index offset",
                                  "file size"};
    for (int i = 0; i < 5; ++i)
        if (stored[i] != expect[i])
            r.FailAt(240 + 8 * i, StringPrintf("%s %llu, but the counts give %llu", what[i],
                                               (unsigned long long)stored[i], (unsigned long long)expect[i]));
    h.indexedCount = r.U64();
    if (h.indexedCount > h.count)
        r.FailAt(280, StringPrintf("indexed count %llu exceeds the sample count %llu",
                                   (unsigned long long)h.indexedCount, (unsigned long long)h.count));
    if (size != s.fileSize)
        Fail("%s: offset 0x%llx: file is %llu bytes; header counts (%llu samples) need %llu%s", name.c_str(),
             (unsigned long long)std::min(size, s.fileSize), (unsigned long long)size, (unsigned long long)h.count,
             (unsigned long long)s.fileSize, size < s.fileSize ? " (truncated)" : "");

    cellStart_ = reinterpret_cast<const uint64_t *>(data + s.cells);
    records_ = reinterpret_cast<const RayRecord *>(data + s.records);
    pixelStart_ = reinterpret_cast<const uint64_t *>(data + s.pixels);
    ownIndex_ = reinterpret_cast<const uint32_t *>(data + s.own);

    // Tables must be monotone and end at the count, so every lookup stays in
    // bounds; records must be finite and consistent.
    auto checkTable = [&](const uint64_t *t, uint64_t n, uint64_t total, uint64_t offset, const char *label,
                          const char *totalName) {
        if (t[0] != 0) r.FailAt(offset, StringPrintf("%s must start at 0", label));
        for (uint64_t i = 0; i < n; ++i)
            if (t[i + 1] < t[i] || t[i + 1] > total)
                r.FailAt(offset + 8 * (i + 1), StringPrintf("%s entry %llu (%llu) is out of order or exceeds %llu",
                                                            label, (unsigned long long)(i + 1),
                                                            (unsigned long long)t[i + 1], (unsigned long long)total));
        if (t[n] != total) r.FailAt(offset + 8 * n, StringPrintf("%s must end at the %s", label, totalName));
    };
    checkTable(cellStart_, cells, h.indexedCount, s.cells, "cell table", "indexed count");
    checkTable(pixelStart_, pixels, h.count, s.pixels, "pixel table", "sample count");
    for (uint64_t i = 0; i < h.count; ++i) {
        const RayRecord &rec = records_[i];
        uint64_t at = s.records + i * kRayDbRecordSize;
        const float f[6] = {rec.v1, rec.v2, rec.y1, rec.y2, rec.d2, rec.d1};
        for (float x : f)
            if (!std::isfinite(x)) r.FailAt(at, StringPrintf("record %llu has a non-finite field", (unsigned long long)i));
        if (!(rec.d1 > 0)) r.FailAt(at, StringPrintf("record %llu: receiver depth d1 = %g must be > 0", (unsigned long long)i, rec.d1));
        if (rec.d2 != kUnoccluded && !(rec.d2 >= 0 && rec.d2 <= rec.d1 * 1.00001f))
            r.FailAt(at, StringPrintf("record %llu: d2 = %g must be -1 or within [0, d1]", (unsigned long long)i, rec.d2));
        if (rec.d2 >= 0 && (rec.d2 < h.d2min * 0.99999 || rec.d2 > h.d2max * 1.00001 || noOccluder))
            r.FailAt(at, StringPrintf("record %llu: d2 = %g lies outside the header's depth bounds [%g, %g]",
                                      (unsigned long long)i, rec.d2, h.d2min, h.d2max));
    }
    for (uint64_t i = 0; i < h.count; ++i)
        if (ownIndex_[i] >= h.count)
            r.FailAt(s.own + 4 * i, StringPrintf("own-index entry %llu (%u) exceeds the sample count",
                                                 (unsigned long long)i, ownIndex_[i]));
}

}  // namespace slf
