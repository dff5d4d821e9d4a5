#include "io.h"

#include <csignal>
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <mutex>

namespace slf {

static std::string VStringPrintf(const char *fmt, va_list args) {
    va_list copy;
    va_copy(copy, args);
    int n = vsnprintf(nullptr, 0, fmt, copy);
    va_end(copy);
    std::string s(n > 0 ? size_t(n) : 0, '\0');
    if (n > 0) vsnprintf(s.data(), size_t(n) + 1, fmt, args);
    return s;
}

std::string StringPrintf(const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    std::string s = VStringPrintf(fmt, args);
    va_end(args);
    return s;
}

void Fail(const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    std::string s = VStringPrintf(fmt, args);
    va_end(args);
    throw Error(s);
}

uint16_t CheckPreamble(ByteReader &r, uint64_t available, const uint8_t magic[8], const char *what,
                       uint16_t major, uint32_t headerSize) {
    const char *name = r.Name().c_str();
    if (available == 0) Fail("%s: empty file (expected %s)", name, what);
    uint8_t found[8] = {0};
    if (available >= 8) r.Bytes(found, 8);
    if (available < 8 || std::memcmp(found, magic, 8) != 0)
        Fail("%s: offset 0x0: not %s (wrong magic number; expected %02X %02X %02X %02X %02X %02X %02X %02X)", name,
             what, magic[0], magic[1], magic[2], magic[3], magic[4], magic[5], magic[6], magic[7]);
    uint16_t foundMajor = r.U16(), minor = r.U16();
    if (foundMajor != major)
        r.FailAt(8, StringPrintf("format version %u.%u; this build reads %u.x", foundMajor, minor, major));
    uint32_t size = r.U32();
    if (size != headerSize)
        r.FailAt(12, StringPrintf("header size %u; version %u.%u has %u", size, foundMajor, minor, headerSize));
    if (available < headerSize)
        Fail("%s: offset 0x%llx: truncated header (%llu of %u bytes)", name, (unsigned long long)available,
             (unsigned long long)available, headerSize);
    return minor;
}

void ReadImageSize(ByteReader &r, uint32_t *width, uint32_t *height) {
    const uint64_t at = r.Offset();
    *width = r.U32();
    *height = r.U32();
    if (*width == 0 || *height == 0 || *width > kMaxImageSide || *height > kMaxImageSide ||
        uint64_t(*width) * *height > kMaxPixels)
        r.FailAt(at, StringPrintf("image size %ux%u out of range (1..%u per side)", *width, *height, kMaxImageSide));
}

std::string DisplayName(const std::string &path, bool output) {
    if (path == "-") return output ? "stdout" : "stdin";
    return path;
}

bool MulOverflows(uint64_t a, uint64_t b, uint64_t *out) { return __builtin_mul_overflow(a, b, out); }
bool AddOverflows(uint64_t a, uint64_t b, uint64_t *out) { return __builtin_add_overflow(a, b, out); }

// ---- temporary-file registry, safe to walk from a signal handler ----
namespace {
constexpr int kMaxTemps = 64;
char gTempPaths[kMaxTemps][4096];
std::atomic<bool> gTempUsed[kMaxTemps];
std::mutex gTempMutex;

void CleanupOnSignal(int sig) {
    for (int i = 0; i < kMaxTemps; ++i)
        if (gTempUsed[i].load()) unlink(gTempPaths[i]);
    signal(sig, SIG_DFL);
    raise(sig);
}

int RegisterTemp(const std::string &path) {
    std::lock_guard<std::mutex> lock(gTempMutex);
    if (path.size() >= sizeof(gTempPaths[0])) return -1;
    for (int i = 0; i < kMaxTemps; ++i) {
        if (!gTempUsed[i].load()) {
            std::memcpy(gTempPaths[i], path.c_str(), path.size() + 1);
            gTempUsed[i].store(true);
            return i;
        }
    }
    return -1;
}

void UnregisterTemp(int slot) {
    if (slot < 0) return;
    std::lock_guard<std::mutex> lock(gTempMutex);
    gTempUsed[slot].store(false);
}
}  // namespace

void InstallCleanupSignalHandlers() {
    static std::once_flag once;
    std::call_once(once, [] {
        for (int sig : {SIGINT, SIGTERM, SIGHUP, SIGPIPE}) {
            struct sigaction sa {};
            sa.sa_handler = CleanupOnSignal;
            sigemptyset(&sa.sa_mask);
            sigaction(sig, &sa, nullptr);
        }
    });
}

// ---- OutputFile ----
OutputFile::OutputFile(const std::string &path) : path_(path) {
    if (path.empty()) Fail("empty output path");
    if (path == "-") {
        toStdout_ = true;
        file_ = stdout;
        return;
    }
    InstallCleanupSignalHandlers();
    std::string dir = ".", base = path;
    size_t slash = path.find_last_of('/');
    if (slash != std::string::npos) {
        dir = slash == 0 ? "/" : path.substr(0, slash);
        base = path.substr(slash + 1);
    }
    if (base.empty()) Fail("%s: output path names a directory", path.c_str());
    std::string pattern = dir + "/." + base + ".tmp.XXXXXX";
    std::vector<char> buf(pattern.begin(), pattern.end());
    buf.push_back('\0');
    int fd = mkstemp(buf.data());
    if (fd < 0) Fail("%s: cannot create a temporary file in %s: %s", path.c_str(), dir.c_str(), strerror(errno));
    tmpPath_ = buf.data();
    slot_ = RegisterTemp(tmpPath_);
    fchmod(fd, 0644);
    file_ = fdopen(fd, "wb");
    if (!file_) {
        close(fd);
        unlink(tmpPath_.c_str());
        UnregisterTemp(slot_);
        Fail("%s: cannot open for writing: %s", path.c_str(), strerror(errno));
    }
}

OutputFile::~OutputFile() {
    if (toStdout_ || committed_) return;
    if (file_) fclose(file_);
    unlink(tmpPath_.c_str());
    UnregisterTemp(slot_);
}

void OutputFile::Write(const void *data, size_t size) {
    if (committed_) Fail("%s: write after commit", DisplayName(path_, true).c_str());
    if (size == 0) return;
    if (fwrite(data, 1, size, file_) != size)
        Fail("%s: write failed after %llu bytes: %s", DisplayName(path_, true).c_str(),
             (unsigned long long)written_, strerror(errno));
    written_ += size;
}

void OutputFile::Commit() {
    if (committed_) return;
    const std::string name = DisplayName(path_, true);
    if (fflush(file_) != 0 || ferror(file_)) Fail("%s: write failed: %s", name.c_str(), strerror(errno));
    if (toStdout_) {
        committed_ = true;
        return;
    }
    if (fsync(fileno(file_)) != 0 && errno != EINVAL)
        Fail("%s: fsync failed: %s", name.c_str(), strerror(errno));
    int rc = fclose(file_);
    file_ = nullptr;
    if (rc != 0) Fail("%s: close failed: %s", name.c_str(), strerror(errno));
    if (rename(tmpPath_.c_str(), path_.c_str()) != 0)
        Fail("%s: cannot rename %s into place: %s", name.c_str(), tmpPath_.c_str(), strerror(errno));
    UnregisterTemp(slot_);
    committed_ = true;
}

// ---- inputs ----
InputStream::InputStream(const std::string &path) : name_(DisplayName(path, false)) {
    if (path == "-") {
        fd_ = 0;
    } else {
        fd_ = open(path.c_str(), O_RDONLY | O_CLOEXEC);
        if (fd_ < 0) Fail("%s: cannot open: %s", path.c_str(), strerror(errno));
        ownFd_ = true;
    }
    struct stat st {};
    if (fstat(fd_, &st) == 0 && S_ISREG(st.st_mode)) size_ = st.st_size;
    if (ownFd_ && fstat(fd_, &st) == 0 && S_ISDIR(st.st_mode)) {
        close(fd_);  // the destructor does not run when the constructor throws
        Fail("%s: is a directory", name_.c_str());
    }
}

InputStream::~InputStream() {
    if (ownFd_) close(fd_);
}

size_t InputStream::Read(void *data, size_t size) {
    uint8_t *p = static_cast<uint8_t *>(data);
    size_t done = 0;
    while (done < size) {
        // Linux caps one read() near 2 GiB: loop in bounded chunks.
        size_t chunk = std::min<size_t>(size - done, size_t(1) << 28);
        ssize_t n = read(fd_, p + done, chunk);
        if (n < 0) {
            if (errno == EINTR) continue;
            Fail("%s: read failed at offset %llu: %s", name_.c_str(), (unsigned long long)(offset_ + done),
                 strerror(errno));
        }
        if (n == 0) break;
        done += size_t(n);
    }
    offset_ += done;
    return done;
}

std::vector<uint8_t> ReadWholeFile(const std::string &path) {
    InputStream in(path);
    std::vector<uint8_t> data;
    if (in.Size() >= 0) {
        data.resize(size_t(in.Size()));
        size_t n = in.Read(data.data(), data.size());
        data.resize(n);
        uint8_t extra;
        while (in.Read(&extra, 1) == 1) data.push_back(extra);  // file grew while reading
        return data;
    }
    size_t used = 0;
    data.resize(1 << 20);
    for (;;) {
        size_t n = in.Read(data.data() + used, data.size() - used);
        used += n;
        if (used < data.size()) break;
        data.resize(data.size() * 2);
    }
    data.resize(used);
    return data;
}

MappedFile::MappedFile(const std::string &path) : name_(DisplayName(path, false)) {
    if (path == "-") {
        buffer_ = ReadWholeFile(path);
        data_ = buffer_.data();
        size_ = buffer_.size();
        return;
    }
    int fd = open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) Fail("%s: cannot open: %s", path.c_str(), strerror(errno));
    struct stat st {};
    if (fstat(fd, &st) != 0) {
        close(fd);
        Fail("%s: cannot stat: %s", path.c_str(), strerror(errno));
    }
    if (!S_ISREG(st.st_mode)) {
        close(fd);
        buffer_ = ReadWholeFile(path);
        data_ = buffer_.data();
        size_ = buffer_.size();
        return;
    }
    size_ = uint64_t(st.st_size);
    if (size_ > 0) {
        map_ = mmap(nullptr, size_, PROT_READ, MAP_PRIVATE, fd, 0);
        if (map_ == MAP_FAILED) {
            close(fd);
            Fail("%s: cannot map: %s", path.c_str(), strerror(errno));
        }
        data_ = static_cast<const uint8_t *>(map_);
    }
    close(fd);
}

MappedFile::~MappedFile() {
    if (map_) munmap(map_, size_);
}

void ByteReader::Need(uint64_t n) const {
    if (pos_ > size_ || n > size_ - pos_)
        FailAt(Offset(), StringPrintf("file ends early (needs %llu more bytes, file has %llu)",
                                      (unsigned long long)n, (unsigned long long)(base_ + size_)));
}

void ByteReader::FailAt(uint64_t offset, const std::string &what) const {
    Fail("%s: offset 0x%llx: %s", name_.c_str(), (unsigned long long)offset, what.c_str());
}

}  // namespace slf
