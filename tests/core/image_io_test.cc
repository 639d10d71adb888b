// core/image_io against OpenCV's imgcodecs (linked by this test only): the same pixels for the
// same flags, on files OpenCV writes in every supported format and on the real photographs the
// photo corpus uses where they are installed.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "core/file_io.h"
#include "core/image_io.h"

namespace fs = std::filesystem;
using namespace evn;

namespace {

std::string temp_dir() {
  const fs::path d = fs::temp_directory_path() / ("evn_image_io_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d.string();
}

// Smooth colour content with edges, so lossy codecs and grey conversion see every channel differ.
cv::Mat test_image(int h, int w, int cn) {
  cv::Mat m(h, w, CV_8UC(cn));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < cn; ++c)
        m.ptr<uint8_t>(y)[x * cn + c] = static_cast<uint8_t>((x * (7 + 5 * c) + y * (11 - 3 * c) + (((x / 5 + y / 3) % 2) ? 90 : 0)) % 256);
  return m;
}

void expect_same(const Image8& ours, const cv::Mat& ref, const std::string& what) {
  ASSERT_FALSE(ref.empty()) << what << ": OpenCV read nothing";
  ASSERT_EQ(ref.depth(), CV_8U) << what;
  ASSERT_EQ(ours.width, ref.cols) << what;
  ASSERT_EQ(ours.height, ref.rows) << what;
  ASSERT_EQ(ours.channels, ref.channels()) << what;
  const cv::Mat r = ref.isContinuous() ? ref : ref.clone();
  size_t diff = 0;
  for (size_t i = 0; i < ours.pixels.size(); ++i) diff += ours.pixels[i] != r.data[i];
  EXPECT_EQ(diff, 0u) << what << ": " << diff << " of " << ours.pixels.size() << " bytes differ from cv::imread";
}

void compare_modes(const std::string& file, bool unchanged) {
  expect_same(read_image(file, ImageRead::kGray), cv::imread(file, cv::IMREAD_GRAYSCALE), file + " grey");
  expect_same(read_image(file, ImageRead::kColor), cv::imread(file, cv::IMREAD_COLOR), file + " colour");
  if (unchanged) expect_same(read_image(file, ImageRead::kUnchanged), cv::imread(file, cv::IMREAD_UNCHANGED), file + " unchanged");
}

}  // namespace

TEST(ImageIo, EveryFormatDecodesAsOpenCvDoes) {
  const std::string d = temp_dir();
  const cv::Mat grey = test_image(29, 37, 1), bgr = test_image(29, 37, 3), bgra = test_image(29, 37, 4);
  cv::Mat grey16, bgr16;
  grey.convertTo(grey16, CV_16U, 257.0, 3);
  bgr.convertTo(bgr16, CV_16U, 251.0, 7);
  struct Case {
    std::string name;
    cv::Mat m;
    std::vector<int> params;
    bool unchanged;  // 8-bit files: IMREAD_UNCHANGED compared too
  };
  const std::vector<Case> cases = {
      {"g.png", grey, {}, true},           {"c.png", bgr, {}, true},           {"a.png", bgra, {}, true},
      {"g16.png", grey16, {}, false},      {"c16.png", bgr16, {}, false},      {"i.png", bgr, {cv::IMWRITE_PNG_COMPRESSION, 9}, true},
      {"g.jpg", grey, {cv::IMWRITE_JPEG_QUALITY, 90}, true},                   {"c.jpg", bgr, {cv::IMWRITE_JPEG_QUALITY, 75}, true},
      {"p.jpg", bgr, {cv::IMWRITE_JPEG_PROGRESSIVE, 1}, true},                 {"g.pgm", grey, {}, true},
      {"c.ppm", bgr, {}, true},            {"ga.pgm", grey, {cv::IMWRITE_PXM_BINARY, 0}, true},
      {"ca.ppm", bgr, {cv::IMWRITE_PXM_BINARY, 0}, true},                      {"c.bmp", bgr, {}, true},
      {"g.bmp", grey, {}, true},           {"c.webp", bgr, {cv::IMWRITE_WEBP_QUALITY, 80}, true},
      {"l.webp", bgr, {cv::IMWRITE_WEBP_QUALITY, 101}, true},                  {"a.webp", bgra, {cv::IMWRITE_WEBP_QUALITY, 101}, false},
      {"g.tif", grey, {}, true},           {"c.tif", bgr, {}, true},
  };
  for (const Case& c : cases) {
    const std::string f = d + "/" + c.name;
    ASSERT_TRUE(cv::imwrite(f, c.m, c.params)) << f;
    compare_modes(f, c.unchanged);
  }
  fs::remove_all(d);
}

TEST(ImageIo, JpegExifOrientationIsAppliedAsImreadDoes) {
  std::vector<uint8_t> jpg;
  ASSERT_TRUE(cv::imencode(".jpg", test_image(21, 34, 3), jpg));
  for (int o = 1; o <= 8; ++o)
    for (bool big_endian : {false, true}) {
      // APP1: "Exif\0\0", a TIFF header, IFD0 with the one Orientation entry (SHORT, count 1).
      std::vector<uint8_t> t = big_endian ? std::vector<uint8_t>{'M', 'M', 0, 42, 0, 0, 0, 8, 0, 1, 0x01, 0x12, 0, 3, 0, 0, 0, 1, 0,
                                                                   static_cast<uint8_t>(o), 0, 0, 0, 0, 0, 0}
                                          : std::vector<uint8_t>{'I', 'I', 42, 0, 8, 0, 0, 0, 1, 0, 0x12, 0x01, 3, 0, 1, 0, 0, 0,
                                                                   static_cast<uint8_t>(o), 0, 0, 0, 0, 0, 0, 0};
      std::vector<uint8_t> app = {'E', 'x', 'i', 'f', 0, 0};
      app.insert(app.end(), t.begin(), t.end());
      const size_t len = app.size() + 2;
      const uint8_t marker[6] = {jpg[0], jpg[1], 0xff, 0xe1, static_cast<uint8_t>(len >> 8), static_cast<uint8_t>(len & 0xff)};
      std::vector<uint8_t> f;  // SOI, the APP1 marker and length, its payload, the rest of the file
      f.reserve(6 + app.size() + jpg.size());
      for (uint8_t b : marker) f.push_back(b);
      for (uint8_t b : app) f.push_back(b);
      for (size_t i = 2; i < jpg.size(); ++i) f.push_back(jpg[i]);
      const std::string what = "orientation " + std::to_string(o) + (big_endian ? " MM" : " II");
      expect_same(decode_image(f.data(), f.size(), ImageRead::kColor, what), cv::imdecode(f, cv::IMREAD_COLOR), what);
      expect_same(decode_image(f.data(), f.size(), ImageRead::kGray, what), cv::imdecode(f, cv::IMREAD_GRAYSCALE), what);
      expect_same(decode_image(f.data(), f.size(), ImageRead::kUnchanged, what), cv::imdecode(f, cv::IMREAD_UNCHANGED), what);
    }
}

TEST(ImageIo, PngEncodingRoundTripsAndMatchesImwriteBytes) {
  const std::string d = temp_dir();
  for (int cn : {1, 3, 4}) {
    const cv::Mat m = test_image(17, 23, cn);
    const cv::Mat view = test_image(17, 40, cn)(cv::Rect(5, 0, 23, 17));  // strided rows
    for (const cv::Mat& src : {m, view}) {
      const std::vector<uint8_t> png = encode_png(src.data, src.cols, src.rows, cn, src.step[0]);
      std::vector<uint8_t> ref;
      ASSERT_TRUE(cv::imencode(".png", src, ref));
      EXPECT_EQ(png, ref) << cn << " channels: the bytes cv::imwrite writes (same settings)";
      const Image8 back = decode_image(png.data(), png.size(), ImageRead::kUnchanged, "round trip");
      expect_same(back, src, "round trip " + std::to_string(cn));
    }
  }
  const cv::Mat g = test_image(9, 11, 1);
  write_png(d + "/w.png", g.data, g.cols, g.rows, 1);
  expect_same(read_image(d + "/w.png", ImageRead::kUnchanged), g, "write_png");
  EXPECT_THROW(encode_png(g.data, 11, 9, 2), std::runtime_error);
  fs::remove_all(d);
}

TEST(ImageIo, BadFilesGetErrorsNamingTheFileAndTheProblem) {
  const std::string d = temp_dir();
  auto message = [&](const std::string& name, const std::string& bytes) {
    const std::string f = d + "/" + name;
    write_file_atomic(f, bytes.data(), bytes.size());
    try {
      read_image(f, ImageRead::kGray);
    } catch (const std::exception& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  std::vector<uint8_t> png;
  ASSERT_TRUE(cv::imencode(".png", test_image(40, 40, 3), png));
  const std::string cut(png.begin(), png.begin() + static_cast<long>(png.size() / 2));
  std::string m = message("cut.png", cut);
  EXPECT_NE(m.find("cut.png"), std::string::npos) << m;
  EXPECT_NE(m.find("corrupt PNG"), std::string::npos) << m;
  std::vector<uint8_t> jpg;
  ASSERT_TRUE(cv::imencode(".jpg", test_image(40, 40, 3), jpg));
  m = message("cut.jpg", std::string(jpg.begin(), jpg.begin() + 100));
  EXPECT_NE(m.find("cut.jpg"), std::string::npos) << m;
  m = message("text.png", "hello, not an image");
  EXPECT_NE(m.find("not an image in a supported format"), std::string::npos) << m;
  m = message("wide.pgm", "P5\n4 4\n65535\n" + std::string(32, 'x'));
  EXPECT_NE(m.find("maximum value 65535"), std::string::npos) << m;
  m = message("short.pgm", "P5\n4 4\n255\n" + std::string(5, 'x'));
  EXPECT_NE(m.find("truncated"), std::string::npos) << m;
  m = message("empty.png", "");
  EXPECT_NE(m.find("empty file"), std::string::npos) << m;
  EXPECT_THROW(read_image(d + "/missing.png", ImageRead::kGray), std::runtime_error);
  fs::remove_all(d);
}

TEST(ImageIo, InstalledPhotographsDecodeAsOpenCvDoes) {
  // The photo corpus' sources (train/photos.cc), where installed: a few files from each.
  std::vector<std::string> files;
  for (const char* dir : {"/usr/share/doc/opencv-doc/examples/data", "/usr/share/backgrounds/mate/nature",
                          "/usr/share/backgrounds", "/usr/share/games/etr/terrains"}) {
    std::error_code ec;
    if (!fs::is_directory(dir, ec)) continue;
    std::vector<std::string> here;
    for (const auto& e : fs::directory_iterator(dir, ec)) {
      const std::string x = e.path().extension().string();
      if (e.is_regular_file() && (x == ".jpg" || x == ".png") && e.file_size() < (size_t{3} << 20)) here.push_back(e.path().string());
    }
    std::sort(here.begin(), here.end());
    for (size_t i = 0; i < here.size() && i < 12; i += 3) files.push_back(here[i]);
  }
  if (files.empty()) GTEST_SKIP() << "no photographs installed (scripts/setup.sh installs the corpus' packages)";
  for (const std::string& f : files) {
    expect_same(read_image(f, ImageRead::kGray), cv::imread(f, cv::IMREAD_GRAYSCALE), f + " grey");
    expect_same(read_image(f, ImageRead::kColor), cv::imread(f, cv::IMREAD_COLOR), f + " colour");
  }
}
