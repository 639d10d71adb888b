#pragma once
// 8-bit image files without OpenCV's imgcodecs: that library links GDAL and ~110 more shared
// libraries, and loading them was 0.1 s of every evnexus process (a third of a one-shot 1024x1024
// extraction). PNG (libpng), JPEG (libjpeg-turbo, EXIF orientation applied), PNM (P2/P3/P5/P6),
// BMP (uncompressed 8/24/32-bit), WebP (libwebp) and TIFF (libtiff) decode to the pixels
// cv::imread gives for the same flags, bit for bit (tested against it): the same library calls,
// and OpenCV's fixed-point grey conversions where the codec library does not convert itself.
#include <cstdint>
#include <string>
#include <vector>

namespace evn {

// Rows top to bottom, channels interleaved in OpenCV's order: grey, B G R, or B G R A.
struct Image8 {
  int width = 0, height = 0, channels = 0;
  std::vector<uint8_t> pixels;  // height * width * channels
};

enum class ImageRead {
  kGray,       // cv::IMREAD_GRAYSCALE
  kColor,      // cv::IMREAD_COLOR: B G R
  kUnchanged,  // cv::IMREAD_UNCHANGED for 8-bit files: the stored channels (alpha kept; BMP gives B G R), no EXIF rotation
};

// Throws naming the file and what is wrong (unreadable, unknown or unsupported format, corrupt data).
Image8 read_image(const std::string& path, ImageRead mode);
// The same from bytes in memory; `source` names them in errors.
Image8 decode_image(const uint8_t* data, size_t size, ImageRead mode, const std::string& source);

// PNG bytes of 8-bit pixels (1, 3 = B G R, or 4 = B G R A channels; stride in bytes, 0 = packed),
// with cv::imwrite's settings (SUB filter, zlib level 1, RLE strategy).
std::vector<uint8_t> encode_png(const uint8_t* pixels, int width, int height, int channels, size_t stride = 0);
void write_png(const std::string& path, const uint8_t* pixels, int width, int height, int channels, size_t stride = 0);  // atomic
inline void write_png(const std::string& path, const Image8& im) {
  write_png(path, im.pixels.data(), im.width, im.height, im.channels);
}

}  // namespace evn
