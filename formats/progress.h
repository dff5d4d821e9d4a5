// Progress on stderr, only when stderr is a terminal (never in pipelines or
// logs), rate-limited; safe to call from worker threads.
#pragma once

#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <mutex>
#include <string>

namespace slf {

class Progress {
  public:
    Progress(std::string label, uint64_t total) : label_(std::move(label)), total_(total) {
        enabled_ = isatty(2) && total > 0;
        start_ = std::chrono::steady_clock::now();
    }
    ~Progress() { Done(); }
    void Add(uint64_t n) {
        uint64_t done = done_.fetch_add(n) + n;
        if (!enabled_) return;
        auto now = std::chrono::steady_clock::now();
        std::unique_lock<std::mutex> lock(mutex_, std::try_to_lock);
        if (!lock.owns_lock() || now - last_ < std::chrono::milliseconds(200)) return;
        last_ = now;
        fprintf(stderr, "\r%s: %5.1f%%", label_.c_str(), 100.0 * double(done) / double(total_));
        fflush(stderr);
    }
    void Done() {
        if (enabled_ && !finished_) fprintf(stderr, "\r%s: 100.0%%\n", label_.c_str());
        finished_ = true;
    }
    double Seconds() const {
        return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    }

  private:
    std::string label_;
    uint64_t total_;
    std::atomic<uint64_t> done_{0};
    bool enabled_ = false, finished_ = false;
    std::mutex mutex_;
    std::chrono::steady_clock::time_point start_, last_;
};

}  // namespace slf
