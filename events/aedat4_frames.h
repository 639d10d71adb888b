#pragma once
// The frames of an AEDAT 4.0 file (DAVIS APS frames: COESOT, FE108, ... ship them beside the
// events): the stream whose typeIdentifier is FRME, one dv-processing Frame table per packet:
// timestamp, timestampStartOfFrame, timestampEndOfFrame, timestampStartOfExposure,
// timestampEndOfExposure (i64, us), format (i8: 0 grey, 16 BGR, 24 BGRA, OpenCV's CV_8UC1/3/4
// layout), sizeX, sizeY, positionX, positionY (i16), pixels [u8] (row-major, sizeY x sizeX x
// channels). Packets are compressed as the file header says (events/aedat4.cc).
#include <cstdint>
#include <string>
#include <vector>

namespace evn::events {

struct Aedat4FrameInfo {
  int64_t t_us = 0;                               // the Frame's timestamp
  int64_t exposure_start_us = 0, exposure_end_us = 0;
  int width = 0, height = 0, format = 0;
  uint64_t packet_offset = 0;                     // where its packet starts in the file
};

bool aedat4_has_frames(const std::string& path);  // the header lists a FRME stream
// Every frame's metadata, in file order; damaged packets throw naming the offset.
std::vector<Aedat4FrameInfo> aedat4_frames(const std::string& path);
// One frame's pixels as 8-bit grey, width x height (BGR/BGRA: (299 R + 587 G + 114 B + 500) / 1000).
std::vector<uint8_t> aedat4_frame_gray(const std::string& path, const Aedat4FrameInfo& frame);

}  // namespace evn::events
