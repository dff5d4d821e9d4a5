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

std::vector<uint8_t> EncodeSampleHeader(const SampleFileHeader &h) {
    ByteWriter w;
    w.Bytes(kSampleMagic, 8);
    w.U16(kSampleVersionMajor);
    w.U16(kSampleVersionMinor);
    w.U32(kSampleHeaderSize);
    w.U32(h.width);
    w.U32(h.height);
    w.U64(h.count);
    w.U32(kSampleRecordSize);
    w.U32(0);  // flags, reserved
    WriteLightBlock(w, h.light);
    if (w.bytes.size() != kSampleHeaderSize) Fail("internal: sample header is %zu bytes", w.bytes.size());
    return w.bytes;
}

void WriteSampleFile(const std::string &path, SampleFileHeader header, const std::vector<SampleRecord> &records) {
    OutputFile out(path);
    WriteSampleFile(out, header, records);
    out.Commit();
}

void WriteSampleFile(OutputFile &out, SampleFileHeader header, const std::vector<SampleRecord> &records) {
    header.count = records.size();
    std::string problem = header.light.Validate();
    if (!problem.empty()) Fail("%s: refusing to write: %s", DisplayName(out.Path(), true).c_str(), problem.c_str());
    std::vector<uint8_t> head = EncodeSampleHeader(header);
    out.Write(head.data(), head.size());
    // Records straight into a chunk (little-endian host, as ByteWriter): a
    // ByteWriter per record was a third of sample's time outside tracing.
    constexpr size_t kChunk = 4096;
    std::vector<uint8_t> buf(kSampleRecordSize * kChunk);
    size_t used = 0;
    for (size_t i = 0; i < records.size(); ++i) {
        const SampleRecord &r = records[i];
        uint8_t *p = buf.data() + used;
        const float f[6] = {r.x1, r.x2, r.d1, r.y1, r.y2, r.d2};
        std::memcpy(p, &r.pixel, 4);
        std::memcpy(p + 4, f, sizeof f);
        used += kSampleRecordSize;
        if (used == buf.size() || i + 1 == records.size()) {
            out.Write(buf.data(), used);
            used = 0;
        }
    }
}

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
    uint32_t flags = r.U32();
    if (flags != 0) r.FailAt(36, StringPrintf("reserved flags 0x%x must be zero", flags));
    h.light = ReadLightBlock(r);

    uint64_t dataBytes;
    if (MulOverflows(h.count, kSampleRecordSize, &dataBytes) || dataBytes > (uint64_t(1) << 62))
        r.FailAt(24, StringPrintf("record count %llu is impossibly large", (unsigned long long)h.count));
    if (in.Size() >= 0) {
        uint64_t expect = kSampleHeaderSize + dataBytes;
        if (uint64_t(in.Size()) != expect)
            r.FailAt(24, StringPrintf("record count %llu needs a file of %llu bytes, file has %lld",
                                      (unsigned long long)h.count, (unsigned long long)expect,
                                      (long long)in.Size()));
        sf.records.reserve(size_t(h.count));
    }
    // Decode in chunks; for pipes the vector grows only with data that arrived.
    std::vector<uint8_t> chunk(size_t(kSampleRecordSize) * 65536);
    uint64_t index = 0;
    while (index < h.count) {
        uint64_t want = std::min<uint64_t>(h.count - index, 65536);
        uint64_t chunkStart = in.Offset();
        size_t n = in.Read(chunk.data(), size_t(want * kSampleRecordSize));
        if (n < want * kSampleRecordSize)
            Fail("%s: offset 0x%llx: truncated: header promises %llu records, data ends inside record %llu",
                 name.c_str(), (unsigned long long)(chunkStart + n), (unsigned long long)h.count,
                 (unsigned long long)(index + n / kSampleRecordSize));
        ByteReader cr(chunk.data(), n, name, chunkStart);
        for (uint64_t i = 0; i < want; ++i, ++index) {
            uint64_t at = cr.Offset();
            SampleRecord rec;
            rec.pixel = cr.U32();
            rec.x1 = cr.F32();
            rec.x2 = cr.F32();
            rec.d1 = cr.F32();
            rec.y1 = cr.F32();
            rec.y2 = cr.F32();
            rec.d2 = cr.F32();
            std::string problem = CheckSampleRecord(rec, h);
            if (!problem.empty())
                cr.FailAt(at, StringPrintf("record %llu: %s", (unsigned long long)index, problem.c_str()));
            sf.records.push_back(rec);
        }
    }
    uint8_t extra;
    if (in.Read(&extra, 1) != 0)
        Fail("%s: offset 0x%llx: unexpected data after the last of %llu records", name.c_str(),
             (unsigned long long)(in.Offset() - 1), (unsigned long long)h.count);
    return sf;
}

}  // namespace slf
