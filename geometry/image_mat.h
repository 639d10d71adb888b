#pragma once
// core/image_io.h for code that works on cv::Mat: decode into a Mat, encode a Mat as PNG.
#include <opencv2/core.hpp>

#include "core/error.h"
#include "core/image_io.h"

namespace evn::geometry {

// CV_8UC1 / CV_8UC3 (B G R) / CV_8UC4, as cv::imread gives for the same mode; throws naming the file.
inline cv::Mat read_image_mat(const std::string& path, ImageRead mode) {
  const Image8 im = read_image(path, mode);
  return cv::Mat(im.height, im.width, CV_8UC(im.channels), const_cast<uint8_t*>(im.pixels.data())).clone();
}

// 8-bit Mats of 1, 3 (B G R) or 4 channels.
inline std::vector<uint8_t> encode_png(const cv::Mat& m) {
  if (m.depth() != CV_8U) fail("image", "encode_png: a Mat of depth ", m.depth(), "; expected 8-bit (CV_8U)");
  return evn::encode_png(m.data, m.cols, m.rows, m.channels(), m.step[0]);
}
inline void write_png(const std::string& path, const cv::Mat& m) {
  if (m.depth() != CV_8U) fail("image", path, ": a Mat of depth ", m.depth(), "; expected 8-bit (CV_8U)");
  evn::write_png(path, m.data, m.cols, m.rows, m.channels(), m.step[0]);
}

}  // namespace evn::geometry
