// The registry of event-file formats (open_event_file) and the windowed read over any of them.
// Depends on the format files (events/formats.h), never the other way round.
#include "events/readers.h"

#include <algorithm>
#include <cctype>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "events/format_base.h"
#include "events/formats.h"
#include "events/hdf5_events.h"

namespace evn::events {
namespace {

bool ends_with(const std::string& s, const std::string& e) {
  return s.size() >= e.size() && std::equal(e.rbegin(), e.rend(), s.rbegin(),
                                            [](char a, char b) { return std::tolower(a) == std::tolower(b); });
}

// What detection looks at: the first 16 bytes, the extension, and for .raw the encoding its
// '%' header names ("2.0" / "3.0" from "% evt", else from "% format EVT2/EVT3").
struct Probe {
  std::string path;
  char head[16] = {0};
  std::string raw_encoding;
  bool magic(const char* m, size_t n) const { return std::memcmp(head, m, n) == 0; }
  bool ext(const char* e) const { return ends_with(path, e); }
};

struct Format {
  const char* name;
  bool (*detect)(const Probe&);
  std::unique_ptr<EventReader> (*open)(const std::string&);
};

// One line per format, tried in order (magic numbers before extensions).
const Format kFormats[] = {
    {"npy", [](const Probe& p) { return p.magic("\x93NUMPY", 6); }, open_npy},
    {"aedat4", [](const Probe& p) { return p.magic("#!AER-DAT4", 10); }, open_aedat4},
    {"aedat2", [](const Probe& p) { return p.magic("#!AER-DAT2", 10); }, open_aedat2},
    {"hdf5", [](const Probe& p) { return p.magic("\x89HDF", 4); }, open_hdf5_events},
    {"npz", [](const Probe& p) { return p.magic("PK\x03\x04", 4) || p.ext(".npz"); }, open_npz},
    {"dat", [](const Probe& p) { return p.ext(".dat"); }, open_dat},
    {"evt2", [](const Probe& p) { return p.ext(".raw") && p.raw_encoding == "2.0"; }, open_evt2},
    {"evt3", [](const Probe& p) { return p.ext(".raw") && p.raw_encoding == "3.0"; }, open_evt3},
    {"text", [](const Probe& p) { return p.ext(".txt"); }, open_text},
};

}  // namespace

std::unique_ptr<EventReader> open_event_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) fail("events", path, ": cannot open");
  Probe p;
  p.path = path;
  f.read(p.head, sizeof(p.head));
  std::string evt_line;
  if (p.ext(".raw")) {
    EventFileInfo probe;
    f.clear();
    f.seekg(0);
    detail::read_percent_header(f, path, probe);
    auto it = probe.header.find("evt");
    evt_line = it == probe.header.end() ? "" : it->second;
    p.raw_encoding = evt_line;
    auto fmt = probe.header.find("format");
    if (p.raw_encoding != "2.0" && p.raw_encoding != "3.0" && fmt != probe.header.end()) {
      if (fmt->second.rfind("EVT3", 0) == 0) p.raw_encoding = "3.0";
      else if (fmt->second.rfind("EVT2", 0) == 0) p.raw_encoding = "2.0";
    }
  }
  if (p.magic("#!AER-DAT", 9) && !p.magic("#!AER-DAT4", 10) && !p.magic("#!AER-DAT2", 10))
    fail("events", path, ": unsupported AEDAT version '", std::string(p.head, 12), "' (2.0 and 4.0 are supported)");
  for (const Format& fm : kFormats)
    if (fm.detect(p)) return fm.open(path);
  if (p.ext(".raw"))
    fail("events", path, ": RAW header names no supported encoding ('% evt 2.0' / '% evt 3.0'), got '", evt_line, "'");
  fail("events", path, ": unknown event file format (expected .raw EVT2/EVT3, .dat, .npy, .txt or HDF5 .h5/.hdf5)");
}

EventStream read_event_file(const std::string& path, int64_t t0, int64_t t1, EventFileInfo* info, DecodeStats* stats) {
  auto r = open_event_file(path);
  EventStream all;
  if (r->info().format.find("-h5") != std::string::npos && (t0 != INT64_MIN || t1 != INT64_MAX)) {
    all = read_hdf5_window(path, t0, t1);  // seeks with ms_to_idx instead of decoding from the start
  } else if (t0 == INT64_MIN && t1 == INT64_MAX) {
    // Whole file: decode straight into the result; reserve ~ one event per 3 bytes (EVT2: 4-byte words).
    std::error_code ec;
    const auto bytes = std::filesystem::file_size(path, ec);
    const std::string& fmt = r->info().format;
    if (!ec && (fmt == "evt2" || fmt == "evt3" || fmt == "dat")) all.reserve(static_cast<size_t>(bytes / 3));
    while (r->read(all, size_t{1} << 40)) {  // one call: in-memory formats hand their arrays over
    }
  } else {
    if (t0 != INT64_MIN) r->seek(t0);  // RAW: skip to near t0 instead of decoding from the start
    EventStream chunk;
    // Chunks grow from 4 Ki to 1 Mi events: a short window stops decoding soon after t1.
    for (size_t want = 1 << 12;; want = std::min<size_t>(want * 2, 1 << 20)) {
      chunk.x.clear();
      chunk.y.clear();
      chunk.t.clear();
      chunk.p.clear();
      const bool more = r->read(chunk, want);
      const size_t a = chunk.lower_index(t0), b = t1 == INT64_MAX ? chunk.size() : chunk.lower_index(t1);
      if (a < b) all.append(chunk.slice_index(a, b));
      if (!more || (!chunk.empty() && chunk.t.back() >= t1)) break;
    }
  }
  EventFileInfo inf = r->info();
  if (!inf.width) {
    int mx = 0, my = 0;
    for (size_t i = 0; i < all.size(); ++i) {
      mx = std::max<int>(mx, all.x[i]);
      my = std::max<int>(my, all.y[i]);
    }
    if (!all.empty()) {
      inf.width = mx + 1;
      inf.height = my + 1;
      inf.geometry_source = "data";
    }
  }
  all.width = inf.width;
  all.height = inf.height;
  if (info) *info = inf;
  if (stats) *stats = r->stats();
  return all;
}

}  // namespace evn::events
