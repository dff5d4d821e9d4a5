#include "raydb.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace slf {

namespace {
uint64_t Align64(uint64_t x) { return (x + 63) & ~uint64_t(63); }

struct Sections {
    uint64_t records, pixels, own, fileSize;
    uint64_t tallies = 0;  // with kRayDbFlagTallies: the section's offset
};

// Section placement follows from the counts alone (RAYDB.md, "Sections");
// tallyCount < 0: no tally section.
bool PlaceSections(uint64_t recordCount, uint64_t pixelCount, int64_t tallyCount, Sections *s) {
    uint64_t bytes, end;
    s->records = Align64(kRayDbHeaderSize);
    if (MulOverflows(recordCount, kRayDbRecordSize, &bytes) || AddOverflows(s->records, bytes, &end)) return false;
    s->pixels = Align64(end);
    if (MulOverflows(pixelCount + 1, 8, &bytes) || AddOverflows(s->pixels, bytes, &end)) return false;
    s->own = Align64(end);
    if (MulOverflows(recordCount, 4, &bytes) || AddOverflows(s->own, bytes, &end)) return false;
    if (tallyCount >= 0) {
        s->tallies = Align64(end);
        if (MulOverflows(uint64_t(tallyCount), kOwnTallySize, &bytes) || AddOverflows(s->tallies + 8, bytes, &end))
            return false;
    }
    s->fileSize = end;
    return end < (uint64_t(1) << 62);
}
}  // namespace

namespace {
// The file's bytes in order, handed to sink(data, size) section by section
// from the content's own arrays: no copy of the whole file in memory (at 16
// spp a database is most of a gigabyte; building it in one vector first
// cost builddb 1.7-2.3 s of its 4.3 s write on complex at 512x512, most of
// it faulting in the fresh buffer's pages). Returns the bytes emitted.
template <typename Sink>
uint64_t EmitRayDatabase(const RayDbContent &db, Sink &&sink) {
    const RayDbHeader &h = db.header;
    const uint64_t pixels = uint64_t(h.width) * h.height;
    if (db.records.size() != h.count || h.indexedCount > h.count || db.pixelStart.size() != pixels + 1 ||
        db.ownIndex.size() != h.count || db.tallies.size() > pixels)
        Fail("internal: ray database sections do not match the header counts");
    const bool tallies = !db.tallies.empty();
    uint64_t bad = 0;
    const std::string badTally = CheckOwnTallies(db.tallies.data(), db.tallies.size(), h.width, h.height, &bad);
    if (!badTally.empty())
        Fail("refusing to write a ray database: tally %llu: %s", (unsigned long long)bad, badTally.c_str());
    Sections s;
    if (!PlaceSections(h.count, pixels, tallies ? int64_t(db.tallies.size()) : -1, &s))
        Fail("ray database too large");
    ByteWriter w;
    w.Bytes(kRayDbMagic, 8);
    w.U16(kRayDbVersionMajor);
    // Without tallies the file is byte for byte a 2.0 file.
    w.U16(tallies ? kRayDbVersionMinor : 0);
    w.U32(kRayDbHeaderSize);
    w.U32(h.width);
    w.U32(h.height);
    w.U64(h.count);
    w.U32(kRayDbRecordSize);
    w.U32(tallies ? kRayDbFlagTallies : 0);
    WriteLightBlock(w, h.light);
    w.F64(h.d2min);
    w.F64(h.d2max);
    w.U64(h.indexedCount);
    w.U64(s.records);
    w.U64(s.pixels);
    w.U64(s.own);
    w.U64(s.fileSize);
    if (w.bytes.size() != kRayDbHeaderSize) Fail("internal: ray database header is %zu bytes", w.bytes.size());
    uint64_t at = 0;
    auto put = [&](const void *data, uint64_t size) {
        if (size > 0) sink(data, size);
        at += size;
    };
    static const uint8_t kZeros[64] = {};
    auto padTo = [&](uint64_t offset) {
        while (at < offset) put(kZeros, std::min<uint64_t>(sizeof kZeros, offset - at));
    };
    put(w.bytes.data(), w.bytes.size());
    // Little-endian host (io.h, ByteWriter): the arrays are the sections.
    padTo(s.records);
    put(db.records.data(), db.records.size() * sizeof(RayRecord));
    padTo(s.pixels);
    put(db.pixelStart.data(), db.pixelStart.size() * sizeof(uint64_t));
    padTo(s.own);
    put(db.ownIndex.data(), db.ownIndex.size() * sizeof(uint32_t));
    if (tallies) {
        padTo(s.tallies);
        const uint64_t n = db.tallies.size();
        put(&n, 8);
        put(db.tallies.data(), n * sizeof(OwnTally));
    }
    if (at != s.fileSize) Fail("internal: ray database size mismatch");
    return at;
}
}  // namespace

std::vector<uint8_t> EncodeRayDatabase(const RayDbContent &db) {
    std::vector<uint8_t> bytes;
    EmitRayDatabase(db, [&](const void *data, uint64_t size) {
        const uint8_t *b = static_cast<const uint8_t *>(data);
        bytes.insert(bytes.end(), b, b + size);
    });
    return bytes;
}

uint64_t WriteRayDatabase(const std::string &path, const RayDbContent &db) {
    OutputFile out(path);
    const uint64_t size = EmitRayDatabase(db, [&](const void *data, uint64_t n) { out.Write(data, size_t(n)); });
    out.Commit();
    return size;
}

const OwnTally *RayDatabase::Tally(uint32_t pixel) const {
    const OwnTally *end = tallies_ + tallyCount_;
    const OwnTally *it =
        std::lower_bound(tallies_, end, pixel, [](const OwnTally &t, uint32_t p) { return t.pixel < p; });
    return it != end && it->pixel == pixel ? it : nullptr;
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
    // A 1.x file is a real database of an older build: say how to get a 2.0
    // one rather than just naming the version.
    if (size >= 12 && std::memcmp(data, kRayDbMagic, 8) == 0) {
        uint16_t v[2];
        std::memcpy(v, data + 8, 4);
        if (v[0] == 1)
            r.FailAt(8, StringPrintf("ray database format %u.%u (with the grid index that 2.0 dropped); rebuild it "
                                     "with builddb from its sample file",
                                     v[0], v[1]));
    }
    CheckPreamble(r, size, kRayDbMagic, "a ray database", kRayDbVersionMajor, kRayDbHeaderSize);
    RayDbHeader &h = header_;
    ReadImageSize(r, &h.width, &h.height);
    h.count = r.U64();
    if (h.count >= (uint64_t(1) << 32))
        r.FailAt(24, StringPrintf("sample count %llu exceeds the format limit 2^32 - 1", (unsigned long long)h.count));
    uint32_t recordSize = r.U32();
    if (recordSize != kRayDbRecordSize)
        r.FailAt(32, StringPrintf("record size %u; version 2 records are %u bytes", recordSize, kRayDbRecordSize));
    const uint32_t flags = r.U32();
    if (flags & ~kRayDbFlagTallies)
        r.FailAt(36, StringPrintf("reserved flags 0x%x must be zero (bit 0, own-ray tallies after the own index, "
                                  "is the only one defined)",
                                  flags & ~kRayDbFlagTallies));
    h.light = ReadLightBlock(r);
    h.d2min = r.F64();
    h.d2max = r.F64();
    bool noOccluder = h.d2min == -1 && h.d2max == -1;
    if (!noOccluder && !(std::isfinite(h.d2min) && std::isfinite(h.d2max) && h.d2min >= 0 && h.d2max >= h.d2min))
        r.FailAt(176, StringPrintf("depth bounds [%g, %g] invalid (need 0 <= d2min <= d2max, or both -1)", h.d2min,
                                   h.d2max));
    h.indexedCount = r.U64();
    if (h.indexedCount > h.count)
        r.FailAt(192, StringPrintf("indexed count %llu exceeds the sample count %llu",
                                   (unsigned long long)h.indexedCount, (unsigned long long)h.count));
    const uint64_t pixels = uint64_t(h.width) * h.height;
    // The tally count is the tally section's first field: where the
    // sections before it put it, if the file reaches that far.
    int64_t tallyCount = -1;
    if (flags & kRayDbFlagTallies) {
        Sections before;
        if (!PlaceSections(h.count, pixels, -1, &before))
            r.FailAt(24, "header counts describe an impossibly large file");
        const uint64_t at = Align64(before.fileSize);
        if (size < at + 8)
            Fail("%s: offset 0x%llx: file is %llu bytes; flags promise an own-ray tally section at 0x%llx (truncated)",
                 name.c_str(), (unsigned long long)std::min<uint64_t>(size, at), (unsigned long long)size,
                 (unsigned long long)at);
        uint64_t n;
        std::memcpy(&n, data + at, 8);
        if (n > pixels)
            r.FailAt(at, StringPrintf("tally count %llu exceeds the %ux%u image's pixels (one tally per pixel at most)",
                                      (unsigned long long)n, h.width, h.height));
        tallyCount = int64_t(n);
    }
    Sections s;
    if (!PlaceSections(h.count, pixels, tallyCount, &s))
        r.FailAt(24, "header counts describe an impossibly large file");
    uint64_t stored[4];
    for (uint64_t &v : stored) v = r.U64();
    const uint64_t expect[4] = {s.records, s.pixels, s.own, s.fileSize};
    static const char *what[4] = {"records offset", "pixel table offset", "own-index offset", "file size"};
    for (int i = 0; i < 4; ++i)
        if (stored[i] != expect[i])
            r.FailAt(200 + 8 * i, StringPrintf("%s %llu, but the counts give %llu", what[i],
                                               (unsigned long long)stored[i], (unsigned long long)expect[i]));
    if (size != s.fileSize)
        Fail("%s: offset 0x%llx: file is %llu bytes; header counts (%llu samples) need %llu%s", name.c_str(),
             (unsigned long long)std::min(size, s.fileSize), (unsigned long long)size, (unsigned long long)h.count,
             (unsigned long long)s.fileSize, size < s.fileSize ? " (truncated)" : "");

    // Every byte is specified: the gaps before each section are zero.
    const struct {
        uint64_t begin, end;
        const char *before;
    } gaps[4] = {{kRayDbHeaderSize, s.records, "the records"},
                 {s.records + h.count * kRayDbRecordSize, s.pixels, "the pixel table"},
                 {s.pixels + (pixels + 1) * 8, s.own, "the own index"},
                 {s.own + h.count * 4, tallyCount >= 0 ? s.tallies : s.own + h.count * 4, "the tallies"}};
    for (const auto &g : gaps)
        for (uint64_t i = g.begin; i < g.end; ++i)
            if (data[i] != 0)
                r.FailAt(i, StringPrintf("padding before %s must be zero (found 0x%02x)", g.before, data[i]));

    records_ = reinterpret_cast<const RayRecord *>(data + s.records);
    pixelStart_ = reinterpret_cast<const uint64_t *>(data + s.pixels);
    ownIndex_ = reinterpret_cast<const uint32_t *>(data + s.own);
    if (tallyCount >= 0) {
        tallies_ = reinterpret_cast<const OwnTally *>(data + s.tallies + 8);
        tallyCount_ = uint64_t(tallyCount);
        uint64_t bad = 0;
        const std::string problem = CheckOwnTallies(tallies_, tallyCount_, h.width, h.height, &bad);
        if (!problem.empty())
            r.FailAt(s.tallies + 8 + kOwnTallySize * bad,
                     StringPrintf("tally %llu: %s", (unsigned long long)bad, problem.c_str()));
    }

    // The pixel table must be monotone and end at the count, so every lookup
    // stays in bounds; records must be finite and consistent.
    if (pixelStart_[0] != 0) r.FailAt(s.pixels, "pixel table must start at 0");
    for (uint64_t i = 0; i < pixels; ++i)
        if (pixelStart_[i + 1] < pixelStart_[i] || pixelStart_[i + 1] > h.count)
            r.FailAt(s.pixels + 8 * (i + 1),
                     StringPrintf("pixel table entry %llu (%llu) is out of order or exceeds %llu",
                                  (unsigned long long)(i + 1), (unsigned long long)pixelStart_[i + 1],
                                  (unsigned long long)h.count));
    if (pixelStart_[pixels] != h.count) r.FailAt(s.pixels + 8 * pixels, "pixel table must end at the sample count");
    for (uint64_t i = 0; i < h.count; ++i) {
        const RayRecord &rec = records_[i];
        uint64_t at = s.records + i * kRayDbRecordSize;
        const float f[6] = {rec.v1, rec.v2, rec.y1, rec.y2, rec.d2, rec.d1};
        for (float x : f)
            if (!std::isfinite(x)) r.FailAt(at, StringPrintf("record %llu has a non-finite field", (unsigned long long)i));
        if (!(rec.d1 > 0)) r.FailAt(at, StringPrintf("record %llu: receiver depth d1 = %g must be > 0", (unsigned long long)i, rec.d1));
        if (rec.d2 != kUnoccluded && !(rec.d2 >= 0 && rec.d2 <= rec.d1 * 1.00001f))
            r.FailAt(at, StringPrintf("record %llu: d2 = %g must be -1 or within [0, d1]", (unsigned long long)i, rec.d2));
        // A d2 at the record's own depth is no occluder hit, so no bound
        // holds it (SAMPLES.md section 4).
        if (IsOccluderHit(rec.d2, rec.d1) &&
            (rec.d2 < h.d2min * 0.99999 || rec.d2 > h.d2max * 1.00001 || noOccluder))
            r.FailAt(at, StringPrintf("record %llu: d2 = %g lies outside the header's depth bounds [%g, %g]",
                                      (unsigned long long)i, rec.d2, h.d2min, h.d2max));
    }
    // Check 26: a permutation (each record one pixel's own): reconstruct
    // weighs each record by its pixel's rays, in parallel over the pixels.
    std::vector<uint8_t> listed(h.count, 0);
    for (uint64_t i = 0; i < h.count; ++i) {
        if (ownIndex_[i] >= h.count)
            r.FailAt(s.own + 4 * i, StringPrintf("own-index entry %llu (%u) exceeds the sample count",
                                                 (unsigned long long)i, ownIndex_[i]));
        if (listed[ownIndex_[i]]++)
            r.FailAt(s.own + 4 * i, StringPrintf("own-index entry %llu (%u) repeats an earlier entry: the own index "
                                                 "must list every record once",
                                                 (unsigned long long)i, ownIndex_[i]));
    }
}

}  // namespace slf
