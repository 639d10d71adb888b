#pragma once
// SHA-1 (FIPS 180-1), streaming: for git blob ids (recognising superpoint_v1.pth) and the training
// recipe hash in weights metadata. Not for security.
#include <cstddef>
#include <cstdint>
#include <string>

namespace evn {

class Sha1 {
 public:
  void update(const void* data, size_t size);
  void update(const std::string& s) { update(s.data(), s.size()); }
  std::string hex();  // 40 lowercase hex digits; finishes the hash

 private:
  void block(const uint8_t* b);
  uint32_t h_[5] = {0x67452301, 0xEFCDAB89, 0x98BADCFE, 0x10325476, 0xC3D2E1F0};
  uint8_t buf_[64] = {};
  size_t fill_ = 0;
  uint64_t total_ = 0;
};

std::string sha1_hex(const std::string& s);
// The version of this build (CMake's project version).
const char* evnexus_version();

}  // namespace evn
