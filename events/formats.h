#pragma once
// Every event-file format's opener, one per format file (events/<format>.cc). The registry
// (open_event_file in events/readers.cc) picks one from the file's first bytes and extension;
// adding a format is adding its file, a line here and a line in the registry's table.
#include <memory>
#include <string>

#include "events/reader.h"

namespace evn::events {

std::unique_ptr<EventReader> open_evt2(const std::string& path);    // events/evt2.cc
std::unique_ptr<EventReader> open_evt3(const std::string& path);    // events/evt3.cc
std::unique_ptr<EventReader> open_dat(const std::string& path);     // events/dat.cc
std::unique_ptr<EventReader> open_npy(const std::string& path);     // events/npy_events.cc
std::unique_ptr<EventReader> open_npz(const std::string& path);     // events/npy_events.cc
std::unique_ptr<EventReader> open_text(const std::string& path);    // events/text_events.cc
std::unique_ptr<EventReader> open_aedat2(const std::string& path);  // events/aedat2.cc
std::unique_ptr<EventReader> open_aedat4(const std::string& path);  // events/aedat4.cc
std::unique_ptr<EventReader> open_hdf5_events(const std::string& path);  // events/hdf5_events.cc

}  // namespace evn::events
