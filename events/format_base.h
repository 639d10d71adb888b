#pragma once
// Internal to the event readers (events/*.cc): the pieces several formats share. The '%'-line
// header of RAW and DAT files, geometry from it, the block reader of the binary formats (EVT 2.0,
// EVT 3.0, DAT) and the whole-file reader of the in-memory ones (npy, npz, text, AEDAT 2.0).
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "core/error.h"
#include "events/reader.h"

namespace evn::events::detail {

// Reads '%'-prefixed ASCII header lines; returns the byte offset of the binary data.
size_t read_percent_header(std::ifstream& f, const std::string& path, EventFileInfo& info);
// Width and height from "% geometry WxH", else from the plugin name (Gen3 640x480, Gen4.1/IMX636
// 1280x720, IMX8 320x320); a malformed geometry line throws.
void geometry_from_header(EventFileInfo& info);
// Polarity 1 -> +1, 0 or -1 -> -1; anything else throws naming event i.
int8_t polarity(int64_t v, const std::string& path, int64_t i);

// Base for binary formats read in blocks.
class BlockReader : public EventReader {
 protected:
  std::ifstream f_;
  std::vector<uint8_t> buf_;
  size_t pos_ = 0, len_ = 0;
  uint64_t file_offset_ = 0;  // offset of buf_[0] in the file
  int64_t last_t_ = INT64_MIN;

  uint64_t data_start_ = 0, file_size_ = 0;  // set by the subclass after the header

  void open(const std::string& path) {
    f_.open(path, std::ios::binary);
    if (!f_) fail("events", path, ": cannot open");
    info_.path = path;
    std::error_code ec;
    file_size_ = std::filesystem::file_size(path, ec);
  }
  // Restarts buffered reading at byte `off` of the file.
  void reposition(uint64_t off) {
    f_.clear();
    f_.seekg(static_cast<std::streamoff>(off));
    pos_ = len_ = 0;
    file_offset_ = off;
    last_t_ = INT64_MIN;
    stats_ = DecodeStats();
  }
  // Reads up to n words of `size` bytes at word index k of the data (after the header), unbuffered.
  template <class Word>
  std::vector<Word> peek_words(uint64_t k, size_t n) {
    std::vector<Word> w(n);
    std::ifstream g(info_.path, std::ios::binary);
    g.seekg(static_cast<std::streamoff>(data_start_ + k * sizeof(Word)));
    g.read(reinterpret_cast<char*>(w.data()), static_cast<std::streamsize>(n * sizeof(Word)));
    w.resize(static_cast<size_t>(g.gcount()) / sizeof(Word));
    return w;
  }
  uint64_t data_words(size_t word_size) const {
    return file_size_ > data_start_ ? (file_size_ - data_start_) / word_size : 0;
  }
  // Ensures at least n bytes are buffered; returns false at the end of the file.
  bool fill(size_t n) {
    if (len_ - pos_ >= n) return true;
    std::memmove(buf_.data(), buf_.data() + pos_, len_ - pos_);
    file_offset_ += pos_;
    len_ -= pos_;
    pos_ = 0;
    if (buf_.size() < (1u << 20)) buf_.resize(1u << 20);
    f_.read(reinterpret_cast<char*>(buf_.data() + len_), static_cast<std::streamsize>(buf_.size() - len_));
    len_ += static_cast<size_t>(f_.gcount());
    return len_ - pos_ >= n;
  }
  void emit(EventStream& out, int64_t x, int64_t y, int64_t t, int8_t p) {
    if (x < 0 || y < 0 || (info_.width && (x >= info_.width || y >= info_.height)) || x > 65535 || y > 65535) {
      ++stats_.out_of_bounds;
      return;
    }
    if (t < last_t_) {
      ++stats_.time_clamped;
      t = last_t_;
    }
    last_t_ = t;
    out.push(static_cast<uint16_t>(x), static_cast<uint16_t>(y), t, p);
  }
};

// Whole-file formats (npy, text) decode once and hand out chunks.
class MemoryReader : public EventReader {
 public:
  bool read(EventStream& out, size_t max_events) override {
    const size_t n = std::min(max_events, ev_.size() - next_);
    if (out.empty() && next_ == 0 && n == ev_.size() && n > 0) {  // the whole file at once: hand it over
      out.x = std::move(ev_.x);
      out.y = std::move(ev_.y);
      out.t = std::move(ev_.t);
      out.p = std::move(ev_.p);
      ev_ = EventStream();  // exhausted: the next read() returns false
      next_ = 0;
      return true;
    }
    out.append(ev_.slice_index(next_, next_ + n));
    next_ += n;
    return next_ < ev_.size() || n > 0;
  }

 protected:
  EventStream ev_;
  size_t next_ = 0;
};

}  // namespace evn::events::detail
