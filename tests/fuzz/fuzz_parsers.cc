// libFuzzer targets, one per parser (selected at compile time by EVN_FUZZ_FORMAT). The
// input becomes the body of a file with a valid header, so the fuzzer explores the decoders.
// Parsers may throw evn::Error on bad input; anything else (crash, sanitizer report) is a finding.
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <string>

#include "core/error.h"
#include "core/npy.h"
#include "core/pth.h"
#include "core/safetensors.h"
#include "events/aedat4_frames.h"
#include "events/readers.h"
#ifdef EVN_FUZZ_CAMCHAIN
#include "geometry/rectify.h"
#endif

namespace {
const std::string& path() {
  static const std::string p = "/dev/shm/evn_fuzz_" + std::to_string(::getpid()) + "." EVN_FUZZ_EXT;
  return p;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string fmt = EVN_FUZZ_FORMAT;
  try {
    if (fmt == "safetensors") {
      evn::SafeTensors::parse(data, size, "fuzz");
      return 0;
    }
    if (fmt == "npy") {
      evn::npy_parse(data, size, "fuzz");
      return 0;
    }
    if (fmt == "pth") {
      evn::parse_pth(data, size, "fuzz");
      return 0;
    }
#ifdef EVN_FUZZ_CAMCHAIN
    if (fmt == "camchain") {  // the Kalibr yaml (yaml-cpp underneath) and the map text, from the same bytes
      FILE* f = std::fopen(path().c_str(), "wb");
      if (!f) return 0;
      std::fwrite(data, 1, size, f);
      std::fclose(f);
      try {
        const evn::geometry::KalibrCamera k = evn::geometry::read_kalibr_camera(path(), "cam0");
        if (k.has_rectification && static_cast<int64_t>(k.camera.width) * k.camera.height <= 4096) {
          std::vector<float> mx, my;
          evn::geometry::rectify_forward_maps(k, &mx, &my);
        }
      } catch (const evn::Error&) {
      }
      evn::geometry::read_map_text(path(), 4, 3);
      return 0;
    }
#endif
    std::string header;
    if (fmt == "evt2") header = "% evt 2.0\n% geometry 640x480\n% end\n";
    else if (fmt == "evt3") header = "% evt 3.0\n% geometry 1280x720\n% end\n";
    else if (fmt == "dat") header = "% Version 2\n% Width 304\n% Height 240\n";
    else if (fmt == "aedat4") header = "#!AER-DAT4.0\r\n";
    else if (fmt == "aedat2") header = "#!AER-DAT2.0\r\n# DAVIS240C\r\n";
    FILE* f = std::fopen(path().c_str(), "wb");
    if (!f) return 0;
    std::fwrite(header.data(), 1, header.size(), f);
    std::fwrite(data, 1, size, f);
    std::fclose(f);
    if (fmt == "aedat4") {  // the frames stream too: every frame's metadata, then each frame's pixels
      try {
        for (const auto& fr : evn::events::aedat4_frames(path()))
          if (evn::events::aedat4_frame_gray(path(), fr).size() != static_cast<size_t>(fr.width) * fr.height) __builtin_trap();
      } catch (const evn::Error&) {
      }
    }
    evn::events::EventStream e = evn::events::read_event_file(path());
    e.check("fuzz");  // whatever a reader returns must satisfy the stream invariants
  } catch (const evn::Error&) {
  }
  return 0;
}
