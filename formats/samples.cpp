#include "samples.h"

#include <cmath>
#include <cstring>

namespace slf {

std::string CheckSampleRecord(const SampleRecord &r, const SampleFileHeader &h) {
    if (uint64_t(r.pixel) >= uint64_t(h.width) * h.height)
        return StringPrintf("pixel index %u outside the %ux%u image", r.pixel, h.width, h.height);
    const float f[6] = {r.x1, r.x2, r.d1, r.y1, r.y2, r.d2};
    static const char *names[6] = {"x1", "x2", "d1", "y1", "y2", "d2"};
    for (int i = 0; i < 6; ++i)
        if (!std::isfinite(f[i])) return StringPrintf("field %s is not finite", names[i]);
    if (!(r.d1 > 0)) return StringPrintf("receiver depth d1 = %g must be > 0 (receiver behind the light)", r.d1);
    // The light point must lie on the light; allow float rounding of the edge.
    const double slack = 1 + 1e-5;
    const Light &L = h.light;
    bool inside = L.shape == LightShape::Rectangle
                      ? std::fabs(r.y1) <= L.halfExtent[0] * slack && std::fabs(r.y2) <= L.halfExtent[1] * slack
                      : double(r.y1) * r.y1 + double(r.y2) * r.y2 <= L.halfExtent[0] * L.halfExtent[0] * slack * slack;
    if (!inside) return StringPrintf("light point (%g, %g) lies outside the light", r.y1, r.y2);
    if (r.d2 != kUnoccluded && !(r.d2 >= 0 && r.d2 <= r.d1 * float(slack)))
        return StringPrintf("occluder depth d2 = %g must be -1 (unoccluded) or within [0, d1 = %g]", r.d2, r.d1);
    return {};
}

std::string CheckOwnTallies(const OwnTally *t, uint64_t n, uint32_t width, uint32_t height, uint64_t *bad) {
    for (uint64_t i = 0; i < n; ++i) {
        std::string problem = CheckOwnTally(t[i], width, height, i ? int64_t(t[i - 1].pixel) : -1);
        if (!problem.empty()) {
            *bad = i;
            return problem;
        }
    }
    return {};
}

std::string CheckOwnTally(const OwnTally &t, uint32_t width, uint32_t height, int64_t previousPixel) {
    if (uint64_t(t.pixel) >= uint64_t(width) * height)
        return StringPrintf("pixel index %u outside the %ux%u image", t.pixel, width, height);
    if (int64_t(t.pixel) <= previousPixel)
        return StringPrintf("pixel %u follows the tally of pixel %lld (tallies go in ascending pixel order, one per "
                            "pixel)",
                            t.pixel, (long long)previousPixel);
    if (t.rays == 0) return "a tally of 0 rays";
    // A bound that keeps every sum of a pixel's rays in 32 bits and a
    // tally's weights exact to f32 rounding (sample gives at most 65536).
    if (t.rays > kMaxTallyRays) return StringPrintf("a tally of %u rays; at most %u", t.rays, kMaxTallyRays);
    if (t.visibleRays > t.rays) return StringPrintf("%u visible rays of %u", t.visibleRays, t.rays);
    // The profile is at most 1, so the weights lie within [0, rays]; allow
    // float rounding of the sums.
    const double slack = 1 + 1e-5;
    if (!std::isfinite(t.weight) || !(t.weight >= 0 && t.weight <= t.rays * slack))
        return StringPrintf("weight %g must be within [0, rays = %u]", t.weight, t.rays);
    if (!std::isfinite(t.visibleWeight) || !(t.visibleWeight >= 0 && t.visibleWeight <= t.weight))
        return StringPrintf("visible weight %g must be within [0, weight = %g]", t.visibleWeight, t.weight);
    return {};
}

std::vector<uint8_t> EncodeSampleHeader(const SampleFileHeader &h) {
    ByteWriter w;
    w.Bytes(kSampleMagic, 8);
    w.U16(kSampleVersionMajor);
    // Without tallies the file is byte for byte a 1.0 file.
    w.U16(h.flags & kSampleFlagTallies ? kSampleVersionMinor : 0);
    w.U32(kSampleHeaderSize);
    w.U32(h.width);
    w.U32(h.height);
    w.U64(h.count);
    w.U32(kSampleRecordSize);
    w.U32(h.flags);
    WriteLightBlock(w, h.light);
    if (w.bytes.size() != kSampleHeaderSize) Fail("internal: sample header is %zu bytes", w.bytes.size());
    return w.bytes;
}

void WriteSampleFile(const std::string &path, SampleFileHeader header, const std::vector<SampleRecord> &records,
                     const std::vector<OwnTally> &tallies) {
    OutputFile out(path);
    WriteSampleFile(out, header, records, tallies);
    out.Commit();
}

namespace {
void WriteSamplePieces(OutputFile &out, SampleFileHeader header, const SampleRecord *const *pieces,
                       const size_t *sizes, size_t pieceCount, const std::vector<OwnTally> &tallies) {
    header.count = 0;
    for (size_t k = 0; k < pieceCount; ++k) header.count += sizes[k];
    header.flags = tallies.empty() ? 0 : kSampleFlagTallies;
    uint64_t bad = 0;
    const std::string badTally = CheckOwnTallies(tallies.data(), tallies.size(), header.width, header.height, &bad);
    if (!badTally.empty())
        Fail("%s: refusing to write tally %llu: %s", DisplayName(out.Path(), true).c_str(), (unsigned long long)bad,
             badTally.c_str());
    std::string problem = header.light.Validate();
    if (!problem.empty()) Fail("%s: refusing to write: %s", DisplayName(out.Path(), true).c_str(), problem.c_str());
    std::vector<uint8_t> head = EncodeSampleHeader(header);
    out.Write(head.data(), head.size());
    // Records straight into a chunk (little-endian host, as ByteWriter): a
    // ByteWriter per record was a third of sample's time outside tracing.
    constexpr size_t kChunk = 4096;
    std::vector<uint8_t> buf(kSampleRecordSize * kChunk);
    size_t used = 0;
    for (size_t k = 0; k < pieceCount; ++k)
        for (size_t i = 0; i < sizes[k]; ++i) {
            const SampleRecord &r = pieces[k][i];
            uint8_t *p = buf.data() + used;
            const float f[6] = {r.x1, r.x2, r.d1, r.y1, r.y2, r.d2};
            std::memcpy(p, &r.pixel, 4);
            std::memcpy(p + 4, f, sizeof f);
            used += kSampleRecordSize;
            if (used == buf.size()) {
                out.Write(buf.data(), used);
                used = 0;
            }
        }
    if (used > 0) out.Write(buf.data(), used);
    if (tallies.empty()) return;
    const uint64_t n = tallies.size();
    out.Write(&n, 8);
    static_assert(sizeof(OwnTally) == kOwnTallySize, "OwnTally must be packed");
    out.Write(tallies.data(), tallies.size() * sizeof(OwnTally));
}
}  // namespace

void WriteSampleFile(OutputFile &out, SampleFileHeader header, const std::vector<SampleRecord> &records,
                     const std::vector<OwnTally> &tallies) {
    const SampleRecord *piece = records.data();
    const size_t size = records.size();
    WriteSamplePieces(out, header, &piece, &size, 1, tallies);
}

void WriteSampleFile(OutputFile &out, SampleFileHeader header, const std::vector<std::vector<SampleRecord>> &pieces,
                     const std::vector<OwnTally> &tallies) {
    std::vector<const SampleRecord *> data(pieces.size());
    std::vector<size_t> sizes(pieces.size());
    for (size_t k = 0; k < pieces.size(); ++k) data[k] = pieces[k].data(), sizes[k] = pieces[k].size();
    WriteSamplePieces(out, header, data.data(), sizes.data(), pieces.size(), tallies);
}

namespace {
// Reads n items of itemSize bytes in chunks, so a vector grows only with the
// data that arrived (pipes), calling decode(reader, index) per item; a short
// read fails as "truncated: <promise> N <items>, data ends inside <item> K".
template <typename Decode>
void ReadInChunks(InputStream &in, uint64_t n, uint32_t itemSize, const char *promise, const char *items,
                  const char *item, Decode &&decode) {
    constexpr uint64_t kChunkItems = 65536;
    std::vector<uint8_t> chunk(size_t(itemSize) * kChunkItems);
    uint64_t index = 0;
    while (index < n) {
        const uint64_t want = std::min<uint64_t>(n - index, kChunkItems);
        const uint64_t chunkStart = in.Offset();
        const size_t got = in.Read(chunk.data(), size_t(want * itemSize));
        if (got < want * itemSize)
            Fail("%s: offset 0x%llx: truncated: %s %llu %s, data ends inside %s %llu", in.Name().c_str(),
                 (unsigned long long)(chunkStart + got), promise, (unsigned long long)n, items, item,
                 (unsigned long long)(index + got / itemSize));
        ByteReader cr(chunk.data(), got, in.Name(), chunkStart);
        for (uint64_t i = 0; i < want; ++i, ++index) decode(cr, index);
    }
}

// The tally section (SAMPLES.md 2.6): u64 count, then the tallies.
void ReadTallies(InputStream &in, const SampleFileHeader &h, std::vector<OwnTally> *out) {
    const std::string &name = in.Name();
    const uint64_t countAt = in.Offset();
    uint64_t n;
    if (in.Read(&n, 8) != 8)
        Fail("%s: offset 0x%llx: truncated: flags promise an own-ray tally section after the records, the file ends "
             "before its count",
             name.c_str(), (unsigned long long)countAt);
    // At most one tally per pixel: bounds the allocation by the image.
    if (n > uint64_t(h.width) * h.height)
        Fail("%s: offset 0x%llx: tally count %llu exceeds the %ux%u image's pixels (one tally per pixel at most)",
             name.c_str(), (unsigned long long)countAt, (unsigned long long)n, h.width, h.height);
    if (in.Size() >= 0) {
        const uint64_t expect = countAt + 8 + n * kOwnTallySize;
        if (uint64_t(in.Size()) != expect)
            Fail("%s: offset 0x%llx: %llu records and %llu tallies need a file of %llu bytes, file has %lld",
                 name.c_str(), (unsigned long long)countAt, (unsigned long long)h.count, (unsigned long long)n,
                 (unsigned long long)expect, (long long)in.Size());
        out->reserve(size_t(n));
    }
    int64_t previous = -1;
    ReadInChunks(in, n, kOwnTallySize, "the section promises", "tallies", "tally",
                 [&](ByteReader &cr, uint64_t index) {
                     const uint64_t at = cr.Offset();
                     OwnTally t;
                     t.pixel = cr.U32();
                     t.rays = cr.U32();
                     t.visibleRays = cr.U32();
                     t.weight = cr.F32();
                     t.visibleWeight = cr.F32();
                     const std::string problem = CheckOwnTally(t, h.width, h.height, previous);
                     if (!problem.empty())
                         cr.FailAt(at, StringPrintf("tally %llu: %s", (unsigned long long)index, problem.c_str()));
                     previous = t.pixel;
                     out->push_back(t);
                 });
}
}  // namespace

SampleFile ReadSampleFile(const std::string &path) {
    InputStream in(path);
    const std::string &name = in.Name();
    uint8_t head[kSampleHeaderSize];
    size_t got = in.Read(head, sizeof head);
    ByteReader r(head, got, name);
    CheckPreamble(r, got, kSampleMagic, "a sample file", kSampleVersionMajor, kSampleHeaderSize);
    SampleFile sf;
    SampleFileHeader &h = sf.header;
    ReadImageSize(r, &h.width, &h.height);
    h.count = r.U64();
    uint32_t recordSize = r.U32();
    if (recordSize != kSampleRecordSize)
        r.FailAt(32, StringPrintf("record size %u; version 1 records are %u bytes", recordSize, kSampleRecordSize));
    h.flags = r.U32();
    if (h.flags & ~kSampleFlagTallies)
        r.FailAt(36, StringPrintf("reserved flags 0x%x must be zero (bit 0, own-ray tallies after the records, "
                                  "is the only one defined)",
                                  h.flags & ~kSampleFlagTallies));
    h.light = ReadLightBlock(r);
    const bool hasTallies = h.flags & kSampleFlagTallies;

    uint64_t dataBytes;
    if (MulOverflows(h.count, kSampleRecordSize, &dataBytes) || dataBytes > (uint64_t(1) << 62))
        r.FailAt(24, StringPrintf("record count %llu is impossibly large", (unsigned long long)h.count));
    if (in.Size() >= 0) {
        // With tallies the section's own count fixes the rest (ReadTallies).
        uint64_t expect = kSampleHeaderSize + dataBytes;
        if (hasTallies ? uint64_t(in.Size()) < expect + 8 : uint64_t(in.Size()) != expect)
            r.FailAt(24, StringPrintf("record count %llu needs a file of %s%llu bytes%s, file has %lld",
                                      (unsigned long long)h.count, hasTallies ? "at least " : "",
                                      (unsigned long long)(hasTallies ? expect + 8 : expect),
                                      hasTallies ? " (with the tally section's count)" : "", (long long)in.Size()));
        sf.records.reserve(size_t(h.count));
    }
    ReadInChunks(in, h.count, kSampleRecordSize, "header promises", "records", "record",
                 [&](ByteReader &cr, uint64_t index) {
                     const uint64_t at = cr.Offset();
                     SampleRecord rec;
                     rec.pixel = cr.U32();
                     rec.x1 = cr.F32();
                     rec.x2 = cr.F32();
                     rec.d1 = cr.F32();
                     rec.y1 = cr.F32();
                     rec.y2 = cr.F32();
                     rec.d2 = cr.F32();
                     const std::string problem = CheckSampleRecord(rec, h);
                     if (!problem.empty())
                         cr.FailAt(at, StringPrintf("record %llu: %s", (unsigned long long)index, problem.c_str()));
                     sf.records.push_back(rec);
                 });
    if (hasTallies) ReadTallies(in, h, &sf.tallies);
    uint8_t extra;
    if (in.Read(&extra, 1) != 0)
        Fail("%s: offset 0x%llx: unexpected data after the last of %llu %s", name.c_str(),
             (unsigned long long)(in.Offset() - 1),
             (unsigned long long)(hasTallies ? sf.tallies.size() : h.count), hasTallies ? "tallies" : "records");
    return sf;
}

}  // namespace slf
