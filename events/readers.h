#pragma once
// Event files: open_event_file detects the format and returns its reader (the registry,
// events/readers.cc: one line per format); read_event_file reads a time window of any of them.
// Formats (../shared/spec/FORMATS.md): Prophesee RAW EVT 2.0 and EVT 3.0, Prophesee DAT (CD),
// NumPy .npy (structured t/x/y/p or plain [N,4] = t, x, y, p; float t in seconds, integer t in
// microseconds) and .npz, Event Camera Dataset text (t seconds, x, y, p 0/1), AEDAT 2.0 (jAER
// DAVIS) and 4.0, and HDF5 (DSEC, TUM-VIE, MVSEC; events/hdf5_events.h). Each format's reader
// and writer live in their own file (events/formats.h lists them).
#include <cstdint>
#include <memory>
#include <string>

#include "events/event_stream.h"
#include "events/reader.h"

namespace evn::events {

// Detects the format from the extension and the first bytes; throws on unknown formats.
std::unique_ptr<EventReader> open_event_file(const std::string& path);

// Reads the events with t0 <= t < t1 (all by default). When the file does not give the geometry,
// it is taken from the data (max coordinate + 1) and info->geometry_source says "data".
EventStream read_event_file(const std::string& path, int64_t t0 = INT64_MIN, int64_t t1 = INT64_MAX,
                            EventFileInfo* info = nullptr, DecodeStats* stats = nullptr);

// Writers: .npy structured (t<i8, x<u2, y<u2, p|i1), EVT 2.0 and EVT 3.0 (with a "% geometry" line;
// EVT 3.0 uses ADDR_Y / TIME_HIGH / TIME_LOW / ADDR_X words, no vectors). Atomic.
void write_npy_events(const std::string& path, const EventStream& ev);
void write_evt2(const std::string& path, const EventStream& ev);
void write_evt3(const std::string& path, const EventStream& ev);

}  // namespace evn::events
