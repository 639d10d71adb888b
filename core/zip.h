#pragma once
// ZIP archives (.npz, PyTorch .pth >= 1.6): members stored or deflated, no ZIP64, no encryption.
// Every offset is bounds-checked; errors name the file (`what` tags them: "npz", "pth").
#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace evn {

// Member name -> uncompressed bytes.
std::map<std::string, std::vector<uint8_t>> parse_zip(const uint8_t* data, size_t size, const std::string& path,
                                                      const std::string& what);
std::map<std::string, std::vector<uint8_t>> read_zip(const std::string& path, const std::string& what);

}  // namespace evn
