// File plumbing shared by the three stages: atomic outputs, whole-file inputs
// that accept "-" for stdin/stdout, memory mapping, and little-endian
// encoding with byte offsets for error messages.
#pragma once

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "error.h"

namespace slf {

// Image size limit shared by all formats: keeps pixel indices in 32 bits.
constexpr uint32_t kMaxImageSide = 65536;
constexpr uint64_t kMaxPixels = uint64_t(1) << 26;  // 8192 x 8192: bounds every per-pixel allocation

// An output that appears at its final path only when complete: it is written
// to a temporary file in the same directory and renamed by Commit(). If the
// object dies uncommitted, or the process gets SIGINT/SIGTERM/SIGHUP/SIGPIPE,
// the temporary file is removed. Path "-" writes straight to stdout.
class OutputFile {
  public:
    explicit OutputFile(const std::string &path);
    ~OutputFile();
    OutputFile(const OutputFile &) = delete;
    OutputFile &operator=(const OutputFile &) = delete;

    void Write(const void *data, size_t size);
    void Commit();  // flush, check for write errors, fsync, rename
    const std::string &Path() const { return path_; }
    uint64_t BytesWritten() const { return written_; }

  private:
    std::string path_, tmpPath_;
    FILE *file_ = nullptr;
    bool toStdout_ = false, committed_ = false;
    uint64_t written_ = 0;
    int slot_ = -1;
};

// Removes registered temporary files on fatal signals. Called by OutputFile;
// exposed for tests.
void InstallCleanupSignalHandlers();

// Reads a whole file (or stdin for "-") with a read loop, so files over 2 GiB
// are read completely.
std::vector<uint8_t> ReadWholeFile(const std::string &path);

// Sequential reader over a path or stdin ("-") that tracks the byte offset,
// for streaming large sample files without holding them twice.
class InputStream {
  public:
    explicit InputStream(const std::string &path);
    ~InputStream();
    InputStream(const InputStream &) = delete;
    InputStream &operator=(const InputStream &) = delete;
    // Reads up to size bytes; returns the number read (short only at EOF).
    size_t Read(void *data, size_t size);
    uint64_t Offset() const { return offset_; }
    // Size of a regular file, or -1 for pipes.
    int64_t Size() const { return size_; }
    const std::string &Name() const { return name_; }

  private:
    std::string name_;
    int fd_ = -1;
    bool ownFd_ = false;
    uint64_t offset_ = 0;
    int64_t size_ = -1;
};

// A read-only view of a whole file: mmap for regular files, a buffer read from
// stdin for "-".
class MappedFile {
  public:
    explicit MappedFile(const std::string &path);
    ~MappedFile();
    MappedFile(const MappedFile &) = delete;
    MappedFile &operator=(const MappedFile &) = delete;
    const uint8_t *Data() const { return data_; }
    uint64_t Size() const { return size_; }
    const std::string &Name() const { return name_; }

  private:
    std::string name_;
    const uint8_t *data_ = nullptr;
    uint64_t size_ = 0;
    void *map_ = nullptr;
    std::vector<uint8_t> buffer_;
};

// Little-endian encoder into a byte vector.
class ByteWriter {
  public:
    void U16(uint16_t v) { Raw(&v, 2); }
    void U32(uint32_t v) { Raw(&v, 4); }
    void U64(uint64_t v) { Raw(&v, 8); }
    void F32(float v) { Raw(&v, 4); }
    void F64(double v) { Raw(&v, 8); }
    void Bytes(const void *p, size_t n) { Raw(p, n); }
    void PadTo(size_t size) { bytes.resize(size, 0); }
    std::vector<uint8_t> bytes;

  private:
    // This code assumes a little-endian host (x86-64, AArch64); see Makefile.
    void Raw(const void *p, size_t n) {
        const uint8_t *b = static_cast<const uint8_t *>(p);
        bytes.insert(bytes.end(), b, b + n);
    }
};

// Little-endian decoder over a byte range; every read is bounds-checked and
// errors name the file and byte offset.
class ByteReader {
  public:
    ByteReader(const uint8_t *data, uint64_t size, std::string name, uint64_t base = 0)
        : data_(data), size_(size), name_(std::move(name)), base_(base) {}
    uint16_t U16() { return Get<uint16_t>(); }
    uint32_t U32() { return Get<uint32_t>(); }
    uint64_t U64() { return Get<uint64_t>(); }
    float F32() { return Get<float>(); }
    double F64() { return Get<double>(); }
    void Bytes(void *out, size_t n) {
        Need(n);
        std::memcpy(out, data_ + pos_, n);
        pos_ += n;
    }
    void Seek(uint64_t pos) { pos_ = pos; }
    uint64_t Pos() const { return pos_; }
    // Absolute offset in the file of the next byte, for messages.
    uint64_t Offset() const { return base_ + pos_; }
    const std::string &Name() const { return name_; }
    [[noreturn]] void FailAt(uint64_t offset, const std::string &what) const;

  private:
    template <typename T>
    T Get() {
        Need(sizeof(T));
        T v;
        std::memcpy(&v, data_ + pos_, sizeof(T));
        pos_ += sizeof(T);
        return v;
    }
    void Need(uint64_t n) const;
    const uint8_t *data_;
    uint64_t size_, pos_ = 0;
    std::string name_;
    uint64_t base_;
};

// The preamble both binary formats share (formats/SAMPLES.md): an 8-byte
// magic, u16 major and minor version, u32 header size. `available` bytes of
// the file are at `data` (at least the header if the file is long enough).
// Fails unless the magic, the major version and the header size match and the
// whole header is present; returns the minor version and leaves r after the
// header-size field.
uint16_t CheckPreamble(ByteReader &r, uint64_t available, const uint8_t magic[8], const char *what,
                       uint16_t major, uint32_t headerSize);
// Reads the u32 width and height at the reader's position and checks them
// against the shared image limits.
void ReadImageSize(ByteReader &r, uint32_t *width, uint32_t *height);

// Checked arithmetic for sizes computed from untrusted header counts.
bool MulOverflows(uint64_t a, uint64_t b, uint64_t *out);
bool AddOverflows(uint64_t a, uint64_t b, uint64_t *out);

// "stdin"/"stdout" for "-", else the path: for messages.
std::string DisplayName(const std::string &path, bool output);

}  // namespace slf
