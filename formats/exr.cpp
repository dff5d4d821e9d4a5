#include "exr.h"

#include <ImfChannelList.h>
#include <ImfDoubleAttribute.h>
#include <ImfFloatAttribute.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfIO.h>
#include <ImfInputFile.h>
#include <ImfOutputFile.h>
#include <ImfStandardAttributes.h>
#include <ImfStringAttribute.h>
#include <ImfThreading.h>
#include <ImfVecAttribute.h>
#include <ImfVersion.h>
#include <tbb/blocked_range.h>
#ifdef __SSE2__
#include <emmintrin.h>
#endif
#ifdef __SSSE3__
#include <tmmintrin.h>
#endif
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <libdeflate.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>

#include "io.h"

namespace slf {

namespace {

// EXR writing seeks back to fill in the line offsets, so it cannot stream to
// a pipe: encode into memory, then hand the bytes to an OutputFile.
class MemoryOStream : public Imf::OStream {
  public:
    MemoryOStream() : Imf::OStream("memory") {}
    void write(const char c[], int n) override {
        if (pos_ + size_t(n) > bytes.size()) bytes.resize(pos_ + size_t(n));
        std::memcpy(bytes.data() + pos_, c, size_t(n));
        pos_ += size_t(n);
    }
    uint64_t tellp() override { return pos_; }
    void seekp(uint64_t pos) override { pos_ = pos; }
    std::vector<char> bytes;

  private:
    size_t pos_ = 0;
};

class MemoryIStream : public Imf::IStream {
  public:
    MemoryIStream(const std::vector<uint8_t> &data, const std::string &name)
        : Imf::IStream(name.c_str()), data_(data) {}
    bool read(char c[], int n) override {
        // pos_ may be anything a corrupt line-offset table sought to: no wrap-around.
        if (n < 0 || pos_ > data_.size() || uint64_t(n) > data_.size() - pos_)
            throw Iex::InputExc("unexpected end of file");
        std::memcpy(c, data_.data() + pos_, size_t(n));
        pos_ += uint64_t(n);
        return pos_ < data_.size();
    }
    uint64_t tellg() override { return pos_; }
    void seekg(uint64_t pos) override { pos_ = pos; }

  private:
    const std::vector<uint8_t> &data_;
    uint64_t pos_ = 0;
};

const char *kLightAttr = "slf.light";

void PutLight(Imf::Header &h, const Light &l) {
    h.insert(std::string(kLightAttr) + ".shape", Imf::StringAttribute(ToString(l.shape)));
    h.insert(std::string(kLightAttr) + ".profile", Imf::StringAttribute(ToString(l.profile)));
    auto v3 = [](Vec3 v) { return Imf::V3dAttribute(Imath::V3d(v.x, v.y, v.z)); };
    h.insert(std::string(kLightAttr) + ".centre", v3(l.centre));
    h.insert(std::string(kLightAttr) + ".e1", v3(l.e1));
    h.insert(std::string(kLightAttr) + ".e2", v3(l.e2));
    h.insert(std::string(kLightAttr) + ".n", v3(l.n));
    h.insert(std::string(kLightAttr) + ".halfExtent",
             Imf::V2dAttribute(Imath::V2d(l.halfExtent[0], l.halfExtent[1])));
    h.insert(std::string(kLightAttr) + ".sigma", Imf::DoubleAttribute(l.profile == LightProfile::Gaussian ? l.sigma : 0));
    h.insert(std::string(kLightAttr) + ".radiance", Imf::DoubleAttribute(l.radiance));
}

bool GetLight(const Imf::Header &h, const std::string &file, Light *out) {
    auto name = [](const char *f) { return std::string(kLightAttr) + "." + f; };
    if (!h.findTypedAttribute<Imf::StringAttribute>(name("shape"))) return false;
    auto str = [&](const char *f) -> std::string {
        auto *a = h.findTypedAttribute<Imf::StringAttribute>(name(f));
        if (!a) Fail("%s: attribute %s missing or not a string", file.c_str(), name(f).c_str());
        return a->value();
    };
    // Doubles are what writers should write; 32-bit float attributes (what
    // Python's OpenEXR writes for a Python float) are accepted too.
    auto v3 = [&](const char *f) -> Vec3 {
        if (auto *a = h.findTypedAttribute<Imf::V3dAttribute>(name(f))) return {a->value().x, a->value().y, a->value().z};
        if (auto *a = h.findTypedAttribute<Imf::V3fAttribute>(name(f))) return {a->value().x, a->value().y, a->value().z};
        Fail("%s: attribute %s missing or not a v3d (or v3f)", file.c_str(), name(f).c_str());
    };
    auto dbl = [&](const char *f) -> double {
        if (auto *a = h.findTypedAttribute<Imf::DoubleAttribute>(name(f))) return a->value();
        if (auto *a = h.findTypedAttribute<Imf::FloatAttribute>(name(f))) return a->value();
        Fail("%s: attribute %s missing or not a double (or float)", file.c_str(), name(f).c_str());
    };
    Light l;
    std::string shape = str("shape"), profile = str("profile");
    if (shape == "rectangle") l.shape = LightShape::Rectangle;
    else if (shape == "disc") l.shape = LightShape::Disc;
    else Fail("%s: attribute %s = \"%s\"; expected rectangle or disc", file.c_str(), name("shape").c_str(), shape.c_str());
    if (profile == "uniform") l.profile = LightProfile::Uniform;
    else if (profile == "gaussian") l.profile = LightProfile::Gaussian;
    else Fail("%s: attribute %s = \"%s\"; expected uniform or gaussian", file.c_str(), name("profile").c_str(), profile.c_str());
    l.centre = v3("centre");
    l.e1 = v3("e1");
    l.e2 = v3("e2");
    l.n = v3("n");
    if (auto *he = h.findTypedAttribute<Imf::V2dAttribute>(name("halfExtent"))) {
        l.halfExtent[0] = he->value().x;
        l.halfExtent[1] = he->value().y;
    } else if (auto *hf = h.findTypedAttribute<Imf::V2fAttribute>(name("halfExtent"))) {
        l.halfExtent[0] = hf->value().x;
        l.halfExtent[1] = hf->value().y;
    } else {
        Fail("%s: attribute %s missing or not a v2d (or v2f)", file.c_str(), name("halfExtent").c_str());
    }
    l.sigma = dbl("sigma");
    l.radiance = dbl("radiance");
    std::string problem = l.Validate();
    if (!problem.empty()) Fail("%s: slf.light attributes: %s", file.c_str(), problem.c_str());
    *out = l;
    return true;
}

}  // namespace

const std::vector<float> &FloatImage::Channel(const std::string &name, const std::string &fileName) const {
    auto it = channels.find(name);
    if (it == channels.end()) Fail("%s: missing channel %s", fileName.c_str(), name.c_str());
    return it->second;
}

void WriteExr(const std::string &path, const FloatImage &image, const Light *light) {
    OutputFile out(path);
    WriteExr(out, image, light);
    out.Commit();
}

namespace {
// OpenEXR compresses and decompresses its ZIP blocks of 16 lines on a
// thread pool of its own, of no threads unless told: as many as the tool
// may use (its --threads, through tbb's limit).
void UseExrThreads() {
    const int n = int(tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism));
    if (Imf::globalThreadCount() != n) Imf::setGlobalThreadCount(n);
}
}  // namespace

namespace {
// OpenEXR's ZIP transform of a chunk's bytes: the even bytes of `raw`
// (bytes, a chunk's lines, each line every channel's floats) then the odd
// ones, each byte then replaced by its difference to the one before plus
// 128. Written as the pieces of raw: piece k of n bytes (n even) at offset
// o (even) of the chunk.
struct ZipSplitter {
    uint8_t *even, *odd;
    void Add(const uint8_t *p, size_t n, size_t o) {  // n, o even
        uint8_t *e = even + o / 2, *d = odd + o / 2;
        size_t i = 0;
#ifdef __SSE2__
        const __m128i low = _mm_set1_epi16(0x00ff);
        for (; i + 32 <= n; i += 32) {
            const __m128i a = _mm_loadu_si128(reinterpret_cast<const __m128i *>(p + i));
            const __m128i b = _mm_loadu_si128(reinterpret_cast<const __m128i *>(p + i + 16));
            _mm_storeu_si128(reinterpret_cast<__m128i *>(e + i / 2),
                             _mm_packus_epi16(_mm_and_si128(a, low), _mm_and_si128(b, low)));
            _mm_storeu_si128(reinterpret_cast<__m128i *>(d + i / 2),
                             _mm_packus_epi16(_mm_srli_epi16(a, 8), _mm_srli_epi16(b, 8)));
        }
#endif
        for (; i < n; i += 2) e[i / 2] = p[i], d[i / 2] = p[i + 1];
    }
};
// out[i] = in[i] - in[i - 1] + 128 (out[0] = in[0]): OpenEXR's predictor.
void ZipPredict(const uint8_t *in, size_t n, uint8_t *out) {
    if (n == 0) return;
    out[0] = in[0];
    size_t i = 1;
#ifdef __SSE2__
    const __m128i bias = _mm_set1_epi8(char(-128));
    for (; i + 16 <= n; i += 16) {
        const __m128i x = _mm_loadu_si128(reinterpret_cast<const __m128i *>(in + i));
        const __m128i before = _mm_loadu_si128(reinterpret_cast<const __m128i *>(in + i - 1));
        _mm_storeu_si128(reinterpret_cast<__m128i *>(out + i), _mm_add_epi8(_mm_sub_epi8(x, before), bias));
    }
#endif
    for (; i < n; ++i) out[i] = uint8_t(in[i] - in[i - 1] + 128);
}

// The inverses, for the reader: t[i] = t[i - 1] + t[i] - 128 in place
// (a prefix sum of bytes: 16 at a time, in four shifted additions, then the
// last one's carry), and the halves' bytes interleaved back, n of them
// (n even) into out: these loops, one byte at a time, were a third of
// reading a receivers G-buffer.
void ZipUnpredict(uint8_t *t, size_t n) {
    size_t i = 1;
#ifdef __SSSE3__
    if (n > 16) {
        const __m128i bias = _mm_set1_epi8(char(-128)), last = _mm_set1_epi8(15);
        __m128i carry = _mm_set1_epi8(char(t[0]));
        for (; i + 16 <= n; i += 16) {
            __m128i x = _mm_add_epi8(_mm_loadu_si128(reinterpret_cast<const __m128i *>(t + i)), bias);
            x = _mm_add_epi8(x, _mm_slli_si128(x, 1));
            x = _mm_add_epi8(x, _mm_slli_si128(x, 2));
            x = _mm_add_epi8(x, _mm_slli_si128(x, 4));
            x = _mm_add_epi8(x, _mm_slli_si128(x, 8));
            x = _mm_add_epi8(x, carry);
            _mm_storeu_si128(reinterpret_cast<__m128i *>(t + i), x);
            carry = _mm_shuffle_epi8(x, last);
        }
    }
#endif
    for (; i < n; ++i) t[i] = uint8_t(int(t[i - 1]) + int(t[i]) - 128);
}
void ZipInterleave(const uint8_t *even, const uint8_t *odd, size_t n, uint8_t *out) {
    size_t i = 0;
#ifdef __SSE2__
    for (; i + 32 <= n; i += 32) {
        const __m128i e = _mm_loadu_si128(reinterpret_cast<const __m128i *>(even + i / 2));
        const __m128i d = _mm_loadu_si128(reinterpret_cast<const __m128i *>(odd + i / 2));
        _mm_storeu_si128(reinterpret_cast<__m128i *>(out + i), _mm_unpacklo_epi8(e, d));
        _mm_storeu_si128(reinterpret_cast<__m128i *>(out + i + 16), _mm_unpackhi_epi8(e, d));
    }
#endif
    for (; i < n; i += 2) out[i] = even[i / 2], out[i + 1] = odd[i / 2];
}

// OpenEXR's ZIP encoding of a scanline file whose channels are all float,
// done here: chunks in parallel, deflated by libdeflate (OpenEXR's writer
// deflates with zlib on its thread pool: at 1024x1024, reconstruct's 7
// channels took 0.32-0.39 s to write, 0.21-0.24 s this way; libdeflate's
// level 1 measured 2.3 times as fast as zlib's, with files 0.4-5% smaller).
// The file is OpenEXR's format (tests: Exr.FastEncodeMatchesOpenExr): its
// header as OpenEXR writes it (Header::writeTo); the line offsets; each
// chunk of 16 lines, its first y and size, then its bytes through
// ZipSplitter and ZipPredict, deflated (zlib's stream format), or stored as
// they are where that came out no smaller. Pieces of the file go to
// `write` in order. False (and nothing written) for a header it does not
// handle: OpenEXR writes those.
template <class Write>
bool EncodeFloatScanlines(const FloatImage &image, const Imf::Header &h, Write &&write) {
    if (h.compression() != Imf::ZIP_COMPRESSION || h.lineOrder() != Imf::INCREASING_Y) return false;
    // Names over 31 characters need the long-names flag: OpenEXR's writer.
    for (auto it = h.begin(); it != h.end(); ++it)
        if (std::strlen(it.name()) > 31 || std::strlen(it.attribute().typeName()) > 31) return false;
    std::vector<const float *> channels;
    for (auto it = h.channels().begin(); it != h.channels().end(); ++it) {
        if (std::strlen(it.name()) > 31 || it.channel().type != Imf::FLOAT || it.channel().xSampling != 1 ||
            it.channel().ySampling != 1)
            return false;
        auto c = image.channels.find(it.name());
        if (c == image.channels.end()) return false;
        channels.push_back(c->second.data());
    }
    const Imath::Box2i dw = h.dataWindow();
    const size_t W = image.width, H = image.height, nc = channels.size();
    if (nc == 0 || int64_t(dw.max.x) - dw.min.x + 1 != int64_t(W) || int64_t(dw.max.y) - dw.min.y + 1 != int64_t(H))
        return false;
    h.sanityCheck(false);
    constexpr size_t kLines = 16;
    const size_t chunks = (H + kLines - 1) / kLines, rowBytes = W * nc * sizeof(float);
    const int level = std::clamp(h.zipCompressionLevel(), 1, 12);
    std::vector<std::vector<uint8_t>> stored(chunks);
    std::atomic<bool> ok{true};
    tbb::parallel_for(tbb::blocked_range<size_t>(0, chunks), [&](const tbb::blocked_range<size_t> &range) {
        std::unique_ptr<libdeflate_compressor, void (*)(libdeflate_compressor *)> deflate(
            libdeflate_alloc_compressor(level), libdeflate_free_compressor);
        if (!deflate) return void(ok = false);
        std::vector<uint8_t> split, predicted, packed;
        for (size_t c = range.begin(); c < range.end(); ++c) {
            const size_t rows = std::min(kLines, H - c * kLines), raw = rows * rowBytes;
            split.resize(raw);
            predicted.resize(raw);
            ZipSplitter splitter{split.data(), split.data() + (raw + 1) / 2};
            for (size_t r = 0; r < rows; ++r)
                for (size_t k = 0; k < nc; ++k)
                    splitter.Add(reinterpret_cast<const uint8_t *>(channels[k] + (c * kLines + r) * W),
                                 W * sizeof(float), r * rowBytes + k * W * sizeof(float));
            ZipPredict(split.data(), raw, predicted.data());
            packed.resize(libdeflate_zlib_compress_bound(deflate.get(), raw));
            const size_t length =
                libdeflate_zlib_compress(deflate.get(), predicted.data(), raw, packed.data(), packed.size());
            const bool compressed = length > 0 && length < raw;
            const int32_t y = int32_t(int64_t(dw.min.y) + int64_t(c * kLines));
            const int32_t size = int32_t(compressed ? length : raw);
            std::vector<uint8_t> &chunk = stored[c];
            chunk.resize(8);
            std::memcpy(chunk.data(), &y, 4);
            std::memcpy(chunk.data() + 4, &size, 4);
            if (compressed) {
                chunk.insert(chunk.end(), packed.begin(), packed.begin() + long(length));
            } else {  // the lines as they are
                for (size_t r = 0; r < rows; ++r)
                    for (size_t k = 0; k < nc; ++k) {
                        const uint8_t *line = reinterpret_cast<const uint8_t *>(channels[k] + (c * kLines + r) * W);
                        chunk.insert(chunk.end(), line, line + W * sizeof(float));
                    }
            }
        }
    });
    if (!ok) Fail("internal: no memory for a deflate compressor");
    MemoryOStream head;
    const int32_t magic = Imf::MAGIC, version = Imf::EXR_VERSION;  // little-endian, as the file
    head.write(reinterpret_cast<const char *>(&magic), 4);
    head.write(reinterpret_cast<const char *>(&version), 4);
    h.writeTo(head, false);
    uint64_t at = head.tellp() + 8 * chunks;
    for (size_t c = 0; c < chunks; ++c) {
        head.write(reinterpret_cast<const char *>(&at), 8);
        at += stored[c].size();
    }
    write(head.bytes.data(), head.bytes.size());
    for (size_t c = 0; c < chunks; ++c) {
        write(stored[c].data(), stored[c].size());
        std::vector<uint8_t>().swap(stored[c]);
    }
    return true;
}
}  // namespace

void WriteExr(OutputFile &out, const FloatImage &image, const Light *light) {
    const std::string name = DisplayName(out.Path(), true);
    UseExrThreads();
    if (image.width == 0 || image.height == 0) Fail("%s: refusing to write an empty image", name.c_str());
    const size_t n = size_t(image.width) * image.height;
    Imf::Header header(int(image.width), int(image.height));
    header.compression() = Imf::ZIP_COMPRESSION;
    // The fastest level: at 1024x1024 (zlib's) reconstruct's write 0.46-0.68
    // -> 0.35 s and sample's total 1.82 -> 1.69 s, for files 2-6% larger
    // (OpenEXR's default is 4).
    header.zipCompressionLevel() = 1;
    for (const auto &[key, value] : image.stringAttributes) header.insert(key, Imf::StringAttribute(value));
    if (light) PutLight(header, *light);
    Imf::FrameBuffer fb;
    for (const auto &[ch, data] : image.channels) {
        if (data.size() != n) Fail("internal: channel %s has %zu values for %zu pixels", ch.c_str(), data.size(), n);
        header.channels().insert(ch, Imf::Channel(Imf::FLOAT));
        fb.insert(ch, Imf::Slice(Imf::FLOAT, (char *)data.data(), sizeof(float), sizeof(float) * image.width));
    }
    try {
        if (EncodeFloatScanlines(image, header, [&](const void *data, size_t size) { out.Write(data, size); }))
            return;
        MemoryOStream mem;
        {
            Imf::OutputFile file(mem, header);
            file.setFrameBuffer(fb);
            file.writePixels(int(image.height));
        }
        out.Write(mem.bytes.data(), mem.bytes.size());
    } catch (const Error &) {
        throw;
    } catch (const std::exception &e) {
        Fail("%s: OpenEXR error: %s", name.c_str(), e.what());
    }
}

namespace {
// OpenEXR (3.1) allocates header attributes before anything can be checked:
// a string, vector or unknown attribute at the size the file claims, a
// preview at the size its own fields claim. Typed attributes read what
// their type needs whatever the size field says, so a size field that lies
// desynchronises the rest of the header. A 1 KB file could thus make it
// allocate gigabytes (found by the fuzzer). So walk the header first, the
// way OpenEXR reads it, and refuse: a size that disagrees with the type, a
// value larger than the file, a data window out of our limits, and the
// file kinds we never read (tiled, deep, multi-part: RECEIVERS.md 1).
size_t PreCheckHeader(const std::vector<uint8_t> &bytes, const std::string &name) {
    const size_t size = bytes.size();
    const char *file = name.c_str();
    if (size < 8) Fail("%s: truncated OpenEXR header (%zu bytes)", file, size);
    auto u32 = [&](size_t at) {
        return uint32_t(bytes[at]) | uint32_t(bytes[at + 1]) << 8 | uint32_t(bytes[at + 2]) << 16 |
               uint32_t(bytes[at + 3]) << 24;
    };
    const uint32_t version = u32(4);
    if (version & 0x1a00)
        Fail("%s: a %s OpenEXR file; only single-part scanline images are read", file,
             (version & 0x1000) ? "multi-part" : (version & 0x800) ? "deep" : "tiled");
    const size_t maxName = 255;  // OpenEXR's Header::readFrom reads names up to 255 characters
    size_t pos = 8;
    // A null-terminated string of at most maxName characters at pos, not past end.
    auto cstring = [&](const char *what, size_t end) {
        for (size_t k = pos; k < end && k <= pos + maxName; ++k)
            if (bytes[k] == 0) {
                std::string out(reinterpret_cast<const char *>(&bytes[pos]), k - pos);
                for (char &c : out)
                    if (c < 0x20 || c > 0x7e) c = '?';  // printable in messages
                pos = k + 1;
                return out;
            }
        Fail("%s: offset 0x%zx: corrupt OpenEXR header: %s not terminated", file, pos, what);
    };
    static const std::map<std::string, int> kFixed = {
        {"box2i", 16}, {"box2f", 16}, {"compression", 1}, {"lineOrder", 1}, {"envmap", 1}, {"deepImageState", 1},
        {"float", 4},  {"int", 4},    {"double", 8},      {"rational", 8},  {"timecode", 8}, {"v2i", 8},
        {"v2f", 8},    {"v2d", 16},   {"v3i", 12},        {"v3f", 12},      {"v3d", 24},     {"m33f", 36},
        {"m33d", 72},  {"m44f", 64},  {"m44d", 128},      {"keycode", 28},  {"chromaticities", 32},
        {"tiledesc", 9}};
    for (;;) {
        const size_t at = pos;
        const std::string attr = cstring("attribute name", size);
        if (attr.empty()) return pos;  // end of the header: the line offsets follow
        const std::string type = cstring("attribute type", size);
        if (pos + 4 > size) Fail("%s: offset 0x%zx: truncated OpenEXR header (attribute %s)", file, pos, attr.c_str());
        const int32_t n = int32_t(u32(pos));
        pos += 4;
        if (n < 0 || size_t(n) > size - pos)
            Fail("%s: offset 0x%zx: OpenEXR header attribute %s (%s) claims %d bytes, more than the %zu left in the "
                 "file",
                 file, at, attr.c_str(), type.c_str(), int(n), size - pos);
        const size_t end = pos + size_t(n);
        auto fixed = kFixed.find(type);
        if (fixed != kFixed.end() && n != fixed->second)
            Fail("%s: offset 0x%zx: OpenEXR header attribute %s has size %d; a %s is %d bytes", file, at, attr.c_str(),
                 int(n), type.c_str(), fixed->second);
        if (type == "chlist") {  // entries until an empty name: they must fill the size exactly
            for (;;) {
                if (cstring("channel name", end).empty()) break;
                pos += 16;
                if (pos > end) break;
            }
            if (pos != end)
                Fail("%s: offset 0x%zx: OpenEXR channel list %s does not match its size %d", file, at, attr.c_str(),
                     int(n));
        } else if (type == "preview") {
            if (n < 8 || uint64_t(u32(pos)) * u32(pos + 4) * 4 != uint64_t(n - 8))
                Fail("%s: offset 0x%zx: OpenEXR preview image %s does not match its size %d", file, at, attr.c_str(),
                     int(n));
        } else if (type == "idmanifest") {
            Fail("%s: offset 0x%zx: OpenEXR attribute %s: type idmanifest is not supported", file, at, attr.c_str());
        } else if (attr == "dataWindow" && type == "box2i") {
            const int64_t w = int64_t(int32_t(u32(pos + 8))) - int32_t(u32(pos)) + 1;
            const int64_t h = int64_t(int32_t(u32(pos + 12))) - int32_t(u32(pos + 4)) + 1;
            if (w <= 0 || h <= 0 || w > kMaxImageSide || h > kMaxImageSide || uint64_t(w) * uint64_t(h) > kMaxPixels)
                Fail("%s: image size %lldx%lld out of range", file, (long long)w, (long long)h);
        }
        pos = end;
    }
}
}  // namespace

namespace {
uint32_t LoadU32(const uint8_t *p) { return uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24; }

// The pixels of a scanline file whose channels are all 32-bit float at full
// resolution, stored uncompressed or ZIP (16 lines a chunk) or ZIPS (one),
// lines in increasing y, decoded here, chunks in parallel, into image's
// channels (each already width x height). OpenEXR 3.1's readPixels took
// 0.20-0.22 s for the 13 channels of a 1024x1024 receivers G-buffer (0.12 s
// uncompressed: its per-line conversion), this about 0.08 s, the same floats
// to the bit (tests: Exr.FastDecodeMatchesOpenExr). False, with nothing
// trusted, for any other file or anything unexpected in its offsets or
// chunks: the caller then reads it with OpenEXR, which says what is wrong.
// tableAt: where the header ends (PreCheckHeader).
bool DecodeFloatScanlines(const std::vector<uint8_t> &bytes, size_t tableAt, const Imf::Header &h,
                          FloatImage *image) {
    const Imf::Compression compression = h.compression();
    if (compression != Imf::NO_COMPRESSION && compression != Imf::ZIPS_COMPRESSION &&
        compression != Imf::ZIP_COMPRESSION)
        return false;
    if (h.lineOrder() != Imf::INCREASING_Y) return false;
    std::vector<std::vector<float> *> channels;  // in the file's (sorted) order
    for (auto it = h.channels().begin(); it != h.channels().end(); ++it) {
        if (it.channel().type != Imf::FLOAT || it.channel().xSampling != 1 || it.channel().ySampling != 1)
            return false;
        channels.push_back(&image->channels[it.name()]);
    }
    const size_t W = image->width, H = image->height, nc = channels.size();
    if (nc == 0) return false;
    const Imath::Box2i dw = h.dataWindow();
    const size_t lines = compression == Imf::ZIP_COMPRESSION ? 16 : 1, chunks = (H + lines - 1) / lines;
    const size_t size = bytes.size();
    if (tableAt > size || chunks > (size - tableAt) / 8) return false;
    std::atomic<bool> ok{true};
    tbb::parallel_for(tbb::blocked_range<size_t>(0, chunks), [&](const tbb::blocked_range<size_t> &range) {
        std::vector<uint8_t> packed;
        std::unique_ptr<libdeflate_decompressor, void (*)(libdeflate_decompressor *)> inflate(
            libdeflate_alloc_decompressor(), libdeflate_free_decompressor);
        for (size_t c = range.begin(); c < range.end() && ok.load(std::memory_order_relaxed); ++c) {
            uint64_t at = 0;
            std::memcpy(&at, bytes.data() + tableAt + 8 * c, 8);  // little-endian, as the file
            if (at > size || size - at < 8) return void(ok = false);
            const int64_t y = int32_t(LoadU32(bytes.data() + at));
            const uint32_t stored = LoadU32(bytes.data() + at + 4);
            if (y != int64_t(dw.min.y) + int64_t(c * lines) || stored > size - at - 8) return void(ok = false);
            const size_t rows = std::min(lines, H - c * lines), rowBytes = W * nc * sizeof(float);
            const size_t raw = rows * rowBytes;
            const uint8_t *src = bytes.data() + at + 8;
            if (stored != raw) {
                // Compressed only where that came out smaller (OpenEXR
                // stores the chunk as it is otherwise): inflated (libdeflate:
                // 1.6-2.3 times as fast as zlib here), then the byte
                // predictor and the two halves interleaved back.
                if (compression == Imf::NO_COMPRESSION || stored > raw) return void(ok = false);
                packed.resize(raw);
                size_t length = 0;
                if (!inflate || libdeflate_zlib_decompress(inflate.get(), src, stored, packed.data(), raw, &length) !=
                                    LIBDEFLATE_SUCCESS ||
                    length != raw)
                    return void(ok = false);
                ZipUnpredict(packed.data(), raw);
                // raw is a multiple of 4 (floats): the halves are equal,
                // and each line's channel starts at an even byte.
                const uint8_t *even = packed.data(), *odd = packed.data() + raw / 2;
                for (size_t r = 0; r < rows; ++r)
                    for (size_t k = 0; k < nc; ++k) {
                        const size_t o = r * rowBytes + k * W * sizeof(float);
                        ZipInterleave(even + o / 2, odd + o / 2, W * sizeof(float),
                                      reinterpret_cast<uint8_t *>(channels[k]->data() + (c * lines + r) * W));
                    }
                continue;
            }
            for (size_t r = 0; r < rows; ++r)
                for (size_t k = 0; k < nc; ++k)
                    std::memcpy(channels[k]->data() + (c * lines + r) * W, src + r * rowBytes + k * W * sizeof(float),
                                W * sizeof(float));
        }
    });
    return ok;
}
}  // namespace

FloatImage ReadExr(const std::string &path, Light *light, bool *hasLight) {
    const std::string name = DisplayName(path, false);
    std::vector<uint8_t> bytes = ReadWholeFile(path);
    if (bytes.empty()) Fail("%s: empty file (expected OpenEXR)", name.c_str());
    if (bytes.size() < 4 || !(bytes[0] == 0x76 && bytes[1] == 0x2f && bytes[2] == 0x31 && bytes[3] == 0x01))
        Fail("%s: not an OpenEXR file (wrong magic number)", name.c_str());
    const size_t tableAt = PreCheckHeader(bytes, name);
    FloatImage image;
    UseExrThreads();
    try {
        MemoryIStream stream(bytes, name);
        Imf::InputFile file(stream);
        const Imf::Header &h = file.header();
        Imath::Box2i dw = h.dataWindow();
        int64_t w = int64_t(dw.max.x) - dw.min.x + 1, ht = int64_t(dw.max.y) - dw.min.y + 1;
        if (w <= 0 || ht <= 0 || w > kMaxImageSide || ht > kMaxImageSide || uint64_t(w) * uint64_t(ht) > kMaxPixels)
            Fail("%s: image size %lldx%lld out of range", name.c_str(), (long long)w, (long long)ht);
        image.width = uint32_t(w);
        image.height = uint32_t(ht);
        for (auto it = h.begin(); it != h.end(); ++it)
            if (auto *s = dynamic_cast<const Imf::StringAttribute *>(&it.attribute()))
                image.stringAttributes[it.name()] = s->value();
        if (light) {
            bool found = GetLight(h, name, light);
            if (hasLight) *hasLight = found;
        }
        Imf::FrameBuffer fb;
        const size_t n = size_t(w) * size_t(ht);
        // Allocate only what the file can hold: no EXR compression packs
        // floats much beyond deflate's ratio of about 1000:1, so a header
        // that claims more is refused before anything is allocated.
        size_t channelCount = 0;
        for (auto it = h.channels().begin(); it != h.channels().end(); ++it) ++channelCount;
        const double decoded = double(n) * double(channelCount) * sizeof(float);
        if (channelCount > 256 || decoded > 4096.0 * double(bytes.size()) + double(1 << 20))
            Fail("%s: header claims %zu channels of %lldx%lld pixels (%.0f MB), more than a %zu-byte file can hold",
                 name.c_str(), channelCount, (long long)w, (long long)ht, decoded / 1e6, bytes.size());
        std::vector<std::vector<float> *> channels;
        for (auto it = h.channels().begin(); it != h.channels().end(); ++it) {
            if (it.channel().xSampling != 1 || it.channel().ySampling != 1)
                Fail("%s: channel %s is subsampled; only full-resolution channels are supported", name.c_str(), it.name());
            channels.push_back(&image.channels[it.name()]);
        }
        // Their pages first touched in parallel: the 13 channels of a
        // 1024x1024 receivers G-buffer took 0.04 s in one thread.
        tbb::parallel_for(size_t(0), channels.size(), [&](size_t k) { channels[k]->assign(n, 0.0f); });
        size_t k = 0;
        for (auto it = h.channels().begin(); it != h.channels().end(); ++it, ++k) {
            char *base = (char *)channels[k]->data() - (int64_t(dw.min.x) + int64_t(dw.min.y) * w) * int64_t(sizeof(float));
            fb.insert(it.name(), Imf::Slice(Imf::FLOAT, base, sizeof(float), sizeof(float) * size_t(w)));
        }
        if (!DecodeFloatScanlines(bytes, tableAt, h, &image)) {
            file.setFrameBuffer(fb);
            file.readPixels(dw.min.y, dw.max.y);
        }
    } catch (const Error &) {
        throw;
    } catch (const std::exception &e) {
        Fail("%s: OpenEXR error: %s", name.c_str(), e.what());
    }
    return image;
}

// ---- receivers ----
namespace {
const char *kPosition[3] = {"P.X", "P.Y", "P.Z"};
const char *kNormal[3] = {"N.X", "N.Y", "N.Z"};
const char *kAlbedo[3] = {"albedo.R", "albedo.G", "albedo.B"};
const char *kFootprint[2] = {"footprint.U", "footprint.V"};
const char *kReceiversFormat = "slf.format";
const char *kReceiversTag = "receivers 1.0";
}  // namespace

void Receivers::Resize(uint32_t w, uint32_t h) {
    width = w;
    height = h;
    const size_t n = size_t(w) * h;
    mask.assign(n, 0);
    for (auto *c : {&P[0], &P[1], &P[2], &N[0], &N[1], &N[2], &albedo[0], &albedo[1], &albedo[2], &footprint[0],
                    &footprint[1]})
        c->assign(n, 0);
}

void WriteReceivers(const std::string &path, const Receivers &r) {
    OutputFile out(path);
    WriteReceivers(out, r);
    out.Commit();
}

void WriteReceivers(OutputFile &out, const Receivers &r) {
    FloatImage img;
    img.width = r.width;
    img.height = r.height;
    img.stringAttributes[kReceiversFormat] = kReceiversTag;
    img.channels["A"] = r.mask;
    for (int i = 0; i < 3; ++i) {
        img.channels[kPosition[i]] = r.P[i];
        img.channels[kNormal[i]] = r.N[i];
        img.channels[kAlbedo[i]] = r.albedo[i];
    }
    for (int i = 0; i < 2; ++i) img.channels[kFootprint[i]] = r.footprint[i];
    // Optional, for people and tools that look at the file: d1 per pixel.
    std::vector<float> depth(r.mask.size(), 0.0f);
    for (size_t i = 0; i < depth.size(); ++i)
        if (r.Hit(i)) depth[i] = float(r.light.Depth(r.Position(i)));
    img.channels["lightDepth"] = std::move(depth);
    WriteExr(out, img, &r.light);
}

Receivers ReadReceivers(const std::string &path) {
    const std::string name = DisplayName(path, false);
    Light light;
    bool hasLight = false;
    FloatImage img = ReadExr(path, &light, &hasLight);
    if (!hasLight)
        Fail("%s: no slf.light attributes: not a receivers G-buffer (see formats/RECEIVERS.md)", name.c_str());
    auto tag = img.stringAttributes.find(kReceiversFormat);
    if (tag != img.stringAttributes.end() && tag->second.rfind("receivers 1.", 0) != 0)
        Fail("%s: %s = \"%s\"; this build reads receivers 1.x", name.c_str(), kReceiversFormat, tag->second.c_str());
    Receivers r;
    r.width = img.width;
    r.height = img.height;
    r.light = light;
    // Moved out, not copied (12 channels of 4 MB at 1024x1024).
    auto take = [&](const char *channel) {
        img.Channel(channel, name);  // fails if missing
        return std::move(img.channels[channel]);
    };
    r.mask = take("A");
    for (int i = 0; i < 3; ++i) {
        r.P[i] = take(kPosition[i]);
        r.N[i] = take(kNormal[i]);
        r.albedo[i] = take(kAlbedo[i]);
    }
    for (int i = 0; i < 2; ++i) r.footprint[i] = take(kFootprint[i]);
    const size_t n = size_t(r.width) * r.height;
    for (size_t i = 0; i < n; ++i) {
        const float a = r.mask[i];
        if (a != 0 && a != 1)
            Fail("%s: pixel (%zu, %zu): A = %g; must be 0 (no receiver) or 1", name.c_str(), i % r.width,
                 i / r.width, a);
        if (a == 0) continue;
        const Vec3 p = r.Position(i), nn = r.Normal(i);
        if (!IsFinite(p))
            Fail("%s: pixel (%zu, %zu): position P is not finite", name.c_str(), i % r.width, i / r.width);
        if (!IsFinite(nn) || std::fabs(Length(nn) - 1) > 1e-3)
            Fail("%s: pixel (%zu, %zu): normal N is not a unit vector", name.c_str(), i % r.width, i / r.width);
        for (int k = 0; k < 2; ++k)
            if (!(std::isfinite(r.footprint[k][i]) && r.footprint[k][i] > 0))
                Fail("%s: pixel (%zu, %zu): %s = %g must be positive and finite", name.c_str(), i % r.width,
                     i / r.width, kFootprint[k], r.footprint[k][i]);
        for (int k = 0; k < 3; ++k)
            if (!(std::isfinite(r.albedo[k][i]) && r.albedo[k][i] >= 0))
                Fail("%s: pixel (%zu, %zu): %s must be finite and >= 0", name.c_str(), i % r.width, i / r.width,
                     kAlbedo[k]);
    }
    return r;
}

}  // namespace slf
