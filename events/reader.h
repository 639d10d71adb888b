#pragma once
// The interface every event-file format implements (one file per format, events/formats.h), and
// what a read reports. Readers stream: read() decodes the next chunk, so a multi-GB recording
// never has to fit in memory. Polarity is mapped to +1 / -1. Recoverable defects are skipped and
// counted (DecodeStats); structural ones throw, naming the file, the byte offset or field, and the
// value.
#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "events/event_stream.h"

namespace evn::events {

struct DecodeStats {
  uint64_t words = 0;              // raw words / records read
  uint64_t time_high = 0;          // EVT TIME_HIGH words
  uint64_t skipped_other = 0;      // EXT_TRIGGER, OTHERS, CONTINUED, IMU ...: valid, not CD events
  uint64_t unknown = 0;            // undefined word types, skipped
  uint64_t out_of_bounds = 0;      // events outside the geometry, dropped
  uint64_t time_clamped = 0;       // events older than their predecessor, t raised to keep order
  uint64_t before_time_base = 0;   // CD events before the first TIME_HIGH, dropped
  uint64_t bad_packets = 0;        // AEDAT 4.0 packets that failed to decompress or parse, skipped
  // Byte offsets of the first bad packets (at most kMaxBadOffsets) and why each failed.
  static constexpr size_t kMaxBadOffsets = 32;
  std::vector<std::pair<uint64_t, std::string>> bad_packet_offsets;
};

struct EventFileInfo {
  std::string path, format;        // "evt2", "evt3", "dat", "npy", "text"
  int width = 0, height = 0;       // 0 when neither the header nor the format says
  std::string geometry_source;     // "header", "plugin", "data" (max coordinate + 1) or ""
  std::map<std::string, std::string> header;  // "% key value" lines
};

class EventReader {
 public:
  virtual ~EventReader() = default;
  // Appends up to max_events events to out; returns false when the file is exhausted.
  virtual bool read(EventStream& out, size_t max_events) = 0;
  // Moves the reader so that the next read() returns every event with time >= t, and possibly some
  // earlier ones (the caller filters). Returns false where the format cannot seek; the reader is
  // then unchanged. DecodeStats after a seek count from the new position.
  virtual bool seek(int64_t /*t*/) { return false; }
  const EventFileInfo& info() const { return info_; }
  const DecodeStats& stats() const { return stats_; }

 protected:
  EventFileInfo info_;
  DecodeStats stats_;
};

}  // namespace evn::events
