#include "core/image_io.h"

#include <png.h>
#include <tiffio.h>
#include <webp/decode.h>

#include <algorithm>
#include <cctype>
#include <csetjmp>
#include <cstdio>
#include <cstring>
// jpeglib.h needs size_t and FILE declared first.
#include <jerror.h>
#include <jpeglib.h>

#include "core/error.h"
#include "core/file_io.h"

namespace evn {

namespace {

constexpr const char* kWho = "image";

// OpenCV's fixed-point BGR -> grey: imgcodecs' own (utils.cpp: BMP, PNM, TIFF) in 14 bits, and
// cvtColor's (the WebP decoder calls it) in 15 bits; they round a few values differently.
inline uint8_t grey14(int b, int g, int r) { return static_cast<uint8_t>((b * 1868 + g * 9617 + r * 4899 + (1 << 13)) >> 14); }
inline uint8_t grey15(int b, int g, int r) { return static_cast<uint8_t>((b * 3735 + g * 19235 + r * 9798 + (1 << 14)) >> 15); }

// Interleaved B G R (A) -> the requested channels; `rgb`: the source is R G B (A) instead;
// `cvt`: cvtColor's grey rounding.
Image8 convert(const uint8_t* src, int w, int h, int cn, bool rgb, int want, bool cvt = false) {
  Image8 im{w, h, want, std::vector<uint8_t>(static_cast<size_t>(w) * h * want)};
  const size_t n = static_cast<size_t>(w) * h;
  uint8_t* o = im.pixels.data();
  const int bi = rgb ? 2 : 0, ri = rgb ? 0 : 2;
  for (size_t i = 0; i < n; ++i) {
    const uint8_t* p = src + i * cn;
    if (want == 1) {
      o[i] = cn == 1 ? p[0] : cvt ? grey15(p[bi], p[1], p[ri]) : grey14(p[bi], p[1], p[ri]);
    } else {
      const uint8_t b = cn == 1 ? p[0] : p[bi], g = cn == 1 ? p[0] : p[1], r = cn == 1 ? p[0] : p[ri];
      o[i * want] = b;
      o[i * want + 1] = g;
      o[i * want + 2] = r;
      if (want == 4) o[i * want + 3] = cn == 4 ? p[3] : 255;
    }
  }
  return im;
}

// ---- PNG (libpng, with the transformations cv::imread asks for)

struct PngIo {
  const uint8_t* data;
  size_t size, pos;
  char message[256];
};

void png_read_bytes(png_structp png, png_bytep out, png_size_t n) {
  auto* io = static_cast<PngIo*>(png_get_io_ptr(png));
  if (io->pos + n > io->size) png_error(png, "file ends early (truncated)");
  std::memcpy(out, io->data + io->pos, n);
  io->pos += n;
}
void png_fail(png_structp png, png_const_charp msg) {
  auto* io = static_cast<PngIo*>(png_get_error_ptr(png));
  std::snprintf(io->message, sizeof io->message, "%s", msg);
  png_longjmp(png, 1);
}
void png_warn(png_structp, png_const_charp) {}

Image8 decode_png(const uint8_t* data, size_t size, ImageRead mode, const std::string& src) {
  PngIo io{data, size, 0, {0}};
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &io, png_fail, png_warn);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  png_infop end = info ? png_create_info_struct(png) : nullptr;
  if (!end) {
    png_destroy_read_struct(&png, &info, nullptr);
    fail(kWho, src, ": out of memory starting the PNG decoder");
  }
  Image8 im;
  std::vector<png_bytep> rows;
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, &end);
    fail(kWho, src, ": corrupt PNG: ", io.message);
  }
  png_set_read_fn(png, &io, png_read_bytes);
  png_read_info(png, info);
  png_uint_32 w = 0, h = 0;
  int depth = 0, type = 0;
  png_get_IHDR(png, info, &w, &h, &depth, &type, nullptr, nullptr, nullptr);
  // The channels OpenCV reports for the file (PngDecoder::readHeader).
  int stored = 1;
  if (type == PNG_COLOR_TYPE_RGB || type == PNG_COLOR_TYPE_PALETTE) {
    png_bytep trans = nullptr;
    int ntrans = 0;
    png_color_16p tv = nullptr;
    png_get_tRNS(png, info, &trans, &ntrans, &tv);
    stored = ntrans > 0 ? 4 : 3;
  } else if (type == PNG_COLOR_TYPE_GRAY_ALPHA || type == PNG_COLOR_TYPE_RGB_ALPHA) {
    stored = 4;
  }
  if (mode == ImageRead::kUnchanged && depth == 16) {
    png_destroy_read_struct(&png, &info, &end);
    fail(kWho, src, ": a 16-bit PNG; only 8-bit images are read unchanged (read it as grey or colour)");
  }
  const int cn = mode == ImageRead::kGray ? 1 : mode == ImageRead::kColor ? 3 : stored;
  if (depth == 16) png_set_strip_16(png);
  if (cn < 4) png_set_strip_alpha(png);
  else png_set_tRNS_to_alpha(png);
  if (type == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
  if ((type & PNG_COLOR_MASK_COLOR) == 0 && depth < 8) png_set_expand_gray_1_2_4_to_8(png);
  if ((type & PNG_COLOR_MASK_COLOR) && cn > 1) png_set_bgr(png);
  else if (cn > 1) png_set_gray_to_rgb(png);
  else png_set_rgb_to_gray(png, 1, 0.299, 0.587);
  png_set_interlace_handling(png);
  png_read_update_info(png, info);
  im.width = static_cast<int>(w);
  im.height = static_cast<int>(h);
  im.channels = cn;
  im.pixels.resize(static_cast<size_t>(w) * h * cn);
  rows.resize(h);
  for (png_uint_32 y = 0; y < h; ++y) rows[y] = im.pixels.data() + static_cast<size_t>(y) * w * cn;
  png_read_image(png, rows.data());
  png_read_end(png, end);
  png_destroy_read_struct(&png, &info, &end);
  return im;
}

// ---- JPEG (libjpeg-turbo) and its EXIF orientation

struct JpegError {
  jpeg_error_mgr mgr;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX];
};
void jpeg_fail(j_common_ptr c) {
  auto* e = reinterpret_cast<JpegError*>(c->err);
  (*c->err->format_message)(c, e->message);
  std::longjmp(e->jump, 1);
}
void jpeg_quiet(j_common_ptr, int) {}

// The EXIF orientation tag (0x0112) of an APP1 "Exif\0\0" payload; 1 (as stored) when absent.
int exif_orientation(const uint8_t* p, size_t n) {
  if (n < 14 || std::memcmp(p, "Exif\0\0", 6) != 0) return 1;
  const uint8_t* t = p + 6;
  const size_t tn = n - 6;
  const bool le = t[0] == 'I' && t[1] == 'I';
  if (!le && !(t[0] == 'M' && t[1] == 'M')) return 1;
  auto u16 = [&](size_t o) -> unsigned { return le ? t[o] | t[o + 1] << 8 : t[o] << 8 | t[o + 1]; };
  auto u32 = [&](size_t o) -> size_t {
    return le ? size_t{t[o]} | size_t{t[o + 1]} << 8 | size_t{t[o + 2]} << 16 | size_t{t[o + 3]} << 24
              : size_t{t[o]} << 24 | size_t{t[o + 1]} << 16 | size_t{t[o + 2]} << 8 | size_t{t[o + 3]};
  };
  const size_t ifd = u32(4);
  if (ifd + 2 > tn) return 1;
  const unsigned count = u16(ifd);
  for (unsigned i = 0; i < count; ++i) {
    const size_t e = ifd + 2 + 12 * i;
    if (e + 12 > tn) return 1;
    if (u16(e) == 0x0112) {
      const unsigned v = u16(e + 8);
      return v >= 1 && v <= 8 ? static_cast<int>(v) : 1;
    }
  }
  return 1;
}

// cv::imread's ApplyExifOrientation: 2 flip x, 3 flip both, 4 flip y, 5 transpose, 6 transpose +
// flip x (90 degrees clockwise), 7 flip both + transpose, 8 transpose + flip y.
Image8 orient(Image8 im, int o) {
  if (o <= 1) return im;
  const int w = im.width, h = im.height, c = im.channels;
  const bool swap = o >= 5;
  Image8 out{swap ? h : w, swap ? w : h, c, std::vector<uint8_t>(im.pixels.size())};
  for (int y = 0; y < out.height; ++y)
    for (int x = 0; x < out.width; ++x) {
      int sx = 0, sy = 0;  // the source pixel of output (x, y)
      switch (o) {
        case 2: sx = w - 1 - x, sy = y; break;
        case 3: sx = w - 1 - x, sy = h - 1 - y; break;
        case 4: sx = x, sy = h - 1 - y; break;
        case 5: sx = y, sy = x; break;
        case 6: sx = y, sy = h - 1 - x; break;
        case 7: sx = w - 1 - y, sy = h - 1 - x; break;
        default: sx = w - 1 - y, sy = x; break;  // 8
      }
      std::memcpy(&out.pixels[(static_cast<size_t>(y) * out.width + x) * c], &im.pixels[(static_cast<size_t>(sy) * w + sx) * c], c);
    }
  return out;
}

Image8 decode_jpeg(const uint8_t* data, size_t size, ImageRead mode, const std::string& src) {
  jpeg_decompress_struct cinfo{};
  JpegError err{};
  cinfo.err = jpeg_std_error(&err.mgr);
  err.mgr.error_exit = jpeg_fail;
  err.mgr.emit_message = jpeg_quiet;
  Image8 im;
  if (setjmp(err.jump)) {
    jpeg_destroy_decompress(&cinfo);
    fail(kWho, src, ": corrupt JPEG: ", err.message);
  }
  jpeg_create_decompress(&cinfo);
  jpeg_mem_src(&cinfo, data, static_cast<unsigned long>(size));
  jpeg_save_markers(&cinfo, JPEG_APP0 + 1, 0xffff);
  jpeg_read_header(&cinfo, TRUE);
  if (cinfo.num_components == 4) {
    jpeg_destroy_decompress(&cinfo);
    fail(kWho, src, ": a CMYK JPEG (4 components); convert it to RGB or greyscale first");
  }
  const int cn = mode == ImageRead::kGray ? 1 : mode == ImageRead::kColor ? 3 : cinfo.num_components > 1 ? 3 : 1;
  cinfo.out_color_space = cn == 3 ? JCS_EXT_BGR : JCS_GRAYSCALE;
  cinfo.out_color_components = cn;
  int orientation = 1;
  if (mode != ImageRead::kUnchanged)
    for (jpeg_saved_marker_ptr m = cinfo.marker_list; m; m = m->next)
      if (m->marker == JPEG_APP0 + 1) orientation = exif_orientation(m->data, m->data_length);
  jpeg_start_decompress(&cinfo);
  im.width = static_cast<int>(cinfo.output_width);
  im.height = static_cast<int>(cinfo.output_height);
  im.channels = cn;
  im.pixels.resize(static_cast<size_t>(im.width) * im.height * cn);
  while (cinfo.output_scanline < cinfo.output_height) {
    JSAMPROW row = im.pixels.data() + static_cast<size_t>(cinfo.output_scanline) * im.width * cn;
    jpeg_read_scanlines(&cinfo, &row, 1);
  }
  jpeg_finish_decompress(&cinfo);
  jpeg_destroy_decompress(&cinfo);
  return orient(std::move(im), orientation);
}

// ---- PNM: P2/P5 grey, P3/P6 R G B, maxval 255

Image8 decode_pnm(const uint8_t* data, size_t size, ImageRead mode, const std::string& src) {
  const char kind = static_cast<char>(data[1]);
  size_t pos = 2;
  auto next_int = [&](const char* what) {
    for (;;) {  // whitespace and '#' comments
      while (pos < size && std::isspace(data[pos])) ++pos;
      if (pos < size && data[pos] == '#')
        while (pos < size && data[pos] != '\n') ++pos;
      else
        break;
    }
    if (pos >= size || !std::isdigit(data[pos])) fail(kWho, src, ": PNM header: expected the ", what, " at byte ", pos);
    long v = 0;
    while (pos < size && std::isdigit(data[pos]) && v < (1L << 30)) v = v * 10 + (data[pos++] - '0');
    return v;
  };
  if (kind != '2' && kind != '3' && kind != '5' && kind != '6')
    fail(kWho, src, ": PNM type P", kind, " is not supported (P2, P3, P5, P6: grey and colour maps)");
  const long w = next_int("width"), h = next_int("height"), maxval = next_int("maximum value");
  if (w <= 0 || h <= 0 || w > (1 << 16) || h > (1 << 16)) fail(kWho, src, ": PNM size ", w, "x", h, " is out of range");
  if (maxval != 255) fail(kWho, src, ": PNM maximum value ", maxval, "; only 8-bit files (255) are supported");
  const int stored = kind == '2' || kind == '5' ? 1 : 3;
  const size_t n = static_cast<size_t>(w) * h * stored;
  std::vector<uint8_t> px(n);
  if (kind == '5' || kind == '6') {
    ++pos;  // the single whitespace byte after maxval
    if (pos + n > size) fail(kWho, src, ": PNM data has ", size - std::min(size, pos), " bytes, expected ", n, " (truncated)");
    std::memcpy(px.data(), data + pos, n);
  } else {
    for (size_t i = 0; i < n; ++i) {
      const long v = next_int("sample");
      if (v > 255) fail(kWho, src, ": PNM sample ", i, " is ", v, ", above the maximum 255");
      px[i] = static_cast<uint8_t>(v);
    }
  }
  const int cn = mode == ImageRead::kGray ? 1 : mode == ImageRead::kColor ? 3 : stored;
  return convert(px.data(), static_cast<int>(w), static_cast<int>(h), stored, true, cn);
}

// ---- BMP: uncompressed 8-bit (palette), 24- and 32-bit

Image8 decode_bmp(const uint8_t* d, size_t size, ImageRead mode, const std::string& src) {
  auto u32 = [&](size_t o) { return static_cast<uint32_t>(d[o] | d[o + 1] << 8 | d[o + 2] << 16 | static_cast<uint32_t>(d[o + 3]) << 24); };
  auto u16 = [&](size_t o) { return static_cast<unsigned>(d[o] | d[o + 1] << 8); };
  if (size < 54) fail(kWho, src, ": BMP of ", size, " bytes is shorter than its headers");
  const uint32_t offset = u32(10), hsize = u32(14);
  if (hsize < 40) fail(kWho, src, ": BMP header of ", hsize, " bytes (OS/2 bitmaps are not supported)");
  const int32_t w = static_cast<int32_t>(u32(18)), hraw = static_cast<int32_t>(u32(22));
  const unsigned bpp = u16(28);
  const uint32_t compression = u32(30);
  if (compression != 0) fail(kWho, src, ": compressed BMP (compression ", compression, "); only uncompressed bitmaps are supported");
  if (bpp != 8 && bpp != 24 && bpp != 32) fail(kWho, src, ": BMP with ", bpp, " bits per pixel; 8, 24 and 32 are supported");
  const bool top_down = hraw < 0;
  const int h = top_down ? -hraw : hraw;
  if (w <= 0 || h <= 0 || w > (1 << 16) || h > (1 << 16)) fail(kWho, src, ": BMP size ", w, "x", h, " is out of range");
  const size_t stride = (static_cast<size_t>(w) * bpp / 8 + 3) / 4 * 4;
  if (offset + stride * h > size) fail(kWho, src, ": BMP pixel data ends early (truncated)");
  // The palette (B G R x) for 8-bit; grey when every entry is.
  std::vector<uint8_t> pal(256 * 3, 0);
  bool grey_palette = true;
  if (bpp == 8) {
    uint32_t colours = u32(46);
    if (colours == 0 || colours > 256) colours = 256;
    const size_t at = 14 + hsize;
    if (at + 4 * colours > offset) fail(kWho, src, ": BMP palette overlaps the pixel data");
    for (uint32_t i = 0; i < colours; ++i) {
      for (int k = 0; k < 3; ++k) pal[3 * i + k] = d[at + 4 * i + k];
      grey_palette &= pal[3 * i] == pal[3 * i + 1] && pal[3 * i + 1] == pal[3 * i + 2];
    }
  }
  const int stored = bpp == 8 ? (grey_palette ? 1 : 3) : bpp == 32 ? 4 : 3;
  std::vector<uint8_t> px(static_cast<size_t>(w) * h * 3);  // B G R
  for (int y = 0; y < h; ++y) {
    const uint8_t* row = d + offset + stride * static_cast<size_t>(top_down ? y : h - 1 - y);
    uint8_t* o = px.data() + static_cast<size_t>(y) * w * 3;
    for (int x = 0; x < w; ++x)
      for (int k = 0; k < 3; ++k) o[3 * x + k] = bpp == 8 ? pal[3 * row[x] + k] : row[x * (bpp / 8) + k];
  }
  const int cn = mode == ImageRead::kGray ? 1 : mode == ImageRead::kColor ? 3 : std::min(stored, 3);
  return convert(px.data(), w, h, 3, false, cn);
}

// ---- WebP (libwebp)

Image8 decode_webp(const uint8_t* data, size_t size, ImageRead mode, const std::string& src) {
  WebPBitstreamFeatures f;
  if (WebPGetFeatures(data, size, &f) != VP8_STATUS_OK) fail(kWho, src, ": corrupt WebP header");
  const int stored = f.has_alpha ? 4 : 3;
  const int dec = mode == ImageRead::kUnchanged ? stored : mode == ImageRead::kColor ? 3 : stored;
  std::vector<uint8_t> px(static_cast<size_t>(f.width) * f.height * dec);
  const bool ok = dec == 4 ? WebPDecodeBGRAInto(data, size, px.data(), px.size(), f.width * 4) != nullptr
                           : WebPDecodeBGRInto(data, size, px.data(), px.size(), f.width * 3) != nullptr;
  if (!ok) fail(kWho, src, ": corrupt WebP data");
  const int cn = mode == ImageRead::kGray ? 1 : dec;
  if (cn == dec) return Image8{f.width, f.height, cn, std::move(px)};
  return convert(px.data(), f.width, f.height, dec, false, cn, true);
}

// ---- TIFF (libtiff's RGBA interface, top-left origin)

struct TiffIo {
  const uint8_t* data;
  size_t size, pos;
};
tsize_t tiff_read(thandle_t h, tdata_t buf, tsize_t n) {
  auto* io = static_cast<TiffIo*>(h);
  const size_t k = std::min(static_cast<size_t>(n), io->size - std::min(io->size, io->pos));
  std::memcpy(buf, io->data + io->pos, k);
  io->pos += k;
  return static_cast<tsize_t>(k);
}
tsize_t tiff_write(thandle_t, tdata_t, tsize_t) { return 0; }
toff_t tiff_seek(thandle_t h, toff_t off, int whence) {
  auto* io = static_cast<TiffIo*>(h);
  const size_t base = whence == SEEK_SET ? 0 : whence == SEEK_CUR ? io->pos : io->size;
  io->pos = base + static_cast<size_t>(off);
  return io->pos;
}
int tiff_close(thandle_t) { return 0; }
toff_t tiff_size(thandle_t h) { return static_cast<TiffIo*>(h)->size; }
int tiff_map(thandle_t, tdata_t*, toff_t*) { return 0; }
void tiff_unmap(thandle_t, tdata_t, toff_t) {}

Image8 decode_tiff(const uint8_t* data, size_t size, ImageRead mode, const std::string& src) {
  TIFFSetErrorHandler(nullptr);
  TIFFSetWarningHandler(nullptr);
  TiffIo io{data, size, 0};
  TIFF* t = TIFFClientOpen(src.c_str(), "rm", &io, tiff_read, tiff_write, tiff_seek, tiff_close, tiff_size, tiff_map, tiff_unmap);
  if (!t) fail(kWho, src, ": corrupt TIFF header");
  uint32_t w = 0, h = 0;
  uint16_t spp = 1, bps = 8;
  TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &w);
  TIFFGetField(t, TIFFTAG_IMAGELENGTH, &h);
  TIFFGetFieldDefaulted(t, TIFFTAG_SAMPLESPERPIXEL, &spp);
  TIFFGetFieldDefaulted(t, TIFFTAG_BITSPERSAMPLE, &bps);
  if (w == 0 || h == 0 || w > (1u << 16) || h > (1u << 16)) {
    TIFFClose(t);
    fail(kWho, src, ": TIFF size ", w, "x", h, " is out of range");
  }
  if (bps != 8) {
    TIFFClose(t);
    fail(kWho, src, ": TIFF with ", bps, " bits per sample; only 8-bit TIFFs are supported");
  }
  std::vector<uint32_t> raster(static_cast<size_t>(w) * h);
  const int ok = TIFFReadRGBAImageOriented(t, w, h, raster.data(), ORIENTATION_TOPLEFT, 0);
  TIFFClose(t);
  if (!ok) fail(kWho, src, ": TIFF pixel data could not be decoded");
  const int stored = spp == 1 ? 1 : spp == 2 || spp >= 4 ? 4 : 3;
  const int cn = mode == ImageRead::kGray ? 1 : mode == ImageRead::kColor ? 3 : stored;
  std::vector<uint8_t> rgba(raster.size() * 4);
  for (size_t i = 0; i < raster.size(); ++i) {
    const uint32_t p = raster[i];
    rgba[4 * i] = static_cast<uint8_t>(TIFFGetR(p));
    rgba[4 * i + 1] = static_cast<uint8_t>(TIFFGetG(p));
    rgba[4 * i + 2] = static_cast<uint8_t>(TIFFGetB(p));
    rgba[4 * i + 3] = static_cast<uint8_t>(TIFFGetA(p));
  }
  return convert(rgba.data(), static_cast<int>(w), static_cast<int>(h), 4, true, cn);
}

// ---- PNG encoding

void png_write_bytes(png_structp png, png_bytep p, png_size_t n) {
  auto* out = static_cast<std::vector<uint8_t>*>(png_get_io_ptr(png));
  out->insert(out->end(), p, p + n);
}
void png_flush(png_structp) {}

}  // namespace

Image8 decode_image(const uint8_t* d, size_t n, ImageRead mode, const std::string& src) {
  if (n >= 8 && std::memcmp(d, "\x89PNG\r\n\x1a\n", 8) == 0) return decode_png(d, n, mode, src);
  if (n >= 3 && d[0] == 0xff && d[1] == 0xd8 && d[2] == 0xff) return decode_jpeg(d, n, mode, src);
  if (n >= 2 && d[0] == 'P' && d[1] >= '1' && d[1] <= '7') return decode_pnm(d, n, mode, src);
  if (n >= 2 && d[0] == 'B' && d[1] == 'M') return decode_bmp(d, n, mode, src);
  if (n >= 12 && std::memcmp(d, "RIFF", 4) == 0 && std::memcmp(d + 8, "WEBP", 4) == 0) return decode_webp(d, n, mode, src);
  if (n >= 4 && (std::memcmp(d, "II*\0", 4) == 0 || std::memcmp(d, "MM\0*", 4) == 0)) return decode_tiff(d, n, mode, src);
  fail(kWho, src, ": not an image in a supported format (PNG, JPEG, PNM P2/P3/P5/P6, BMP, WebP, TIFF)");
}

Image8 read_image(const std::string& path, ImageRead mode) {
  const std::vector<char> bytes = read_file(path);
  if (bytes.empty()) fail(kWho, path, ": empty file, not an image");
  return decode_image(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size(), mode, path);
}

std::vector<uint8_t> encode_png(const uint8_t* pixels, int w, int h, int cn, size_t stride) {
  if (w <= 0 || h <= 0 || (cn != 1 && cn != 3 && cn != 4))
    fail(kWho, "encode_png: ", w, "x", h, " with ", cn, " channels; expected a non-empty image of 1, 3 or 4 channels");
  if (stride == 0) stride = static_cast<size_t>(w) * cn;
  std::vector<uint8_t> out;
  char message[256] = {0};
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, message, [](png_structp p, png_const_charp m) {
    std::snprintf(static_cast<char*>(png_get_error_ptr(p)), 256, "%s", m);
    png_longjmp(p, 1);
  }, png_warn);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  if (!info) {
    png_destroy_write_struct(&png, nullptr);
    fail(kWho, "encode_png: out of memory starting the PNG encoder");
  }
  std::vector<png_bytep> rows(static_cast<size_t>(h));
  for (int y = 0; y < h; ++y) rows[static_cast<size_t>(y)] = const_cast<png_bytep>(pixels + stride * y);
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    fail(kWho, "encode_png: ", message);
  }
  png_set_write_fn(png, &out, png_write_bytes, png_flush);
  png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_SUB);
  png_set_compression_level(png, 1);
  png_set_compression_strategy(png, 3);  // Z_RLE
  png_set_IHDR(png, info, static_cast<png_uint_32>(w), static_cast<png_uint_32>(h), 8,
               cn == 1 ? PNG_COLOR_TYPE_GRAY : cn == 3 ? PNG_COLOR_TYPE_RGB : PNG_COLOR_TYPE_RGBA, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  png_set_bgr(png);
  png_write_image(png, rows.data());
  png_write_end(png, info);
  png_destroy_write_struct(&png, &info);
  return out;
}

void write_png(const std::string& path, const uint8_t* pixels, int w, int h, int cn, size_t stride) {
  const std::vector<uint8_t> png = encode_png(pixels, w, h, cn, stride);
  write_file_atomic(path, png.data(), png.size());
}

}  // namespace evn
