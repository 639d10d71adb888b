#pragma once
// AEDAT 4.0 (iniVation DV): "#!AER-DAT4.0\r\n", i32 header size, a FlatBuffer IOHeader
// {compression: i32 (0 none, 1/2 LZ4, 3/4 ZSTD), dataTablePosition: i64, infoNode: string (XML)},
// then packets {i32 stream id, i32 size, payload}; each payload (compressed as the header says) is
// a size-prefixed FlatBuffer; "EVTS" packets hold EventPacket{elements: [Event]}, Event = 16-byte
// struct {i64 t (us, absolute), i16 x, i16 y, u8 polarity, 3 pad}. The FlatBuffers are read by
// hand with every offset bounds-checked.
#include <memory>
#include <string>

namespace evn::events {
class EventReader;
std::unique_ptr<EventReader> open_aedat4(const std::string& path);
}  // namespace evn::events
