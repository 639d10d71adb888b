#include "train/photos.h"

#include <sys/stat.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <mutex>
#include <opencv2/imgproc.hpp>
#include <set>

#include "core/error.h"
#include "core/file_io.h"
#include "core/sha1.h"
#include "geometry/image_mat.h"

namespace evn::train {

namespace fs = std::filesystem;

const char* photo_kind_name(PhotoKind k) {
  switch (k) {
    case PhotoKind::kPhotograph: return "photograph";
    case PhotoKind::kRender: return "render";
    case PhotoKind::kTexture: return "texture";
  }
  return "?";
}

const char* photo_split_name(PhotoSplit s) { return s == PhotoSplit::kTraining ? "training" : "validation"; }

std::string photo_directory() {
  const char* d = std::getenv("EVN_PHOTO_DIR");
  return d && *d ? d : "/usr/share/doc/opencv-doc/examples/data";
}

std::string photo_cache_directory() {
  if (const char* d = std::getenv("EVN_CACHE_DIR"); d && *d) return std::string(d) + "/photos";
  if (const char* d = std::getenv("XDG_CACHE_HOME"); d && *d) return std::string(d) + "/evnexus/photos";
  if (const char* d = std::getenv("HOME"); d && *d) return std::string(d) + "/.cache/evnexus/photos";
  return (fs::temp_directory_path() / "evnexus-cache/photos").string();
}

namespace {

constexpr PhotoKind P = PhotoKind::kPhotograph, R = PhotoKind::kRender, X = PhotoKind::kTexture;
constexpr PhotoSplit T = PhotoSplit::kTraining, V = PhotoSplit::kValidation;

struct Row {
  const char* name;
  PhotoKind kind;
  PhotoSplit split;
};

// Chosen by looking at every image each package ships (renders with large flat areas and near-
// duplicates left out). Validation takes about a quarter of each package's photographs; for
// opencv-doc it holds two homography pairs (graf, leuven) and two scenes, so no view of a
// validation photograph is seen in training.
const Row kOpencv[] = {
    {"aloeL.jpg", P, T}, {"aloeR.jpg", P, T}, {"box_in_scene.png", P, T}, {"baboon.jpg", P, T},
    {"fruits.jpg", P, T}, {"board.jpg", P, T}, {"starry_night.jpg", R, T}, {"rubberwhale1.png", P, T},
    {"basketball1.png", P, T}, {"aero1.jpg", P, T}, {"blox.jpg", R, T}, {"butterfly.jpg", P, T},
    {"orange.jpg", P, T}, {"messi5.jpg", P, T}, {"smarties.png", P, T}, {"stuff.jpg", P, T},
    {"HappyFish.jpg", P, T}, {"apple.jpg", P, T}, {"chicky_512.png", P, T}, {"cards.png", P, T},
    {"graf1.png", P, V}, {"graf3.png", P, V}, {"leuvenA.jpg", P, V}, {"leuvenB.jpg", P, V},
    {"building.jpg", P, V}, {"home.jpg", P, V}};
const Row kPlasma[] = {  // /usr/share/wallpapers/<name>/contents/images: several sizes, the largest used
    {"BytheWater", P, T}, {"ColdRipple", P, T}, {"DarkestHour", P, T}, {"FallenLeaf", P, T},
    {"Grey", P, T}, {"Kite", P, T}, {"OneStandsOut", P, T}, {"summer_1am", P, T},
    {"EveningGlow", P, V}, {"Path", P, V}, {"ColorfulCups", P, V},
    {"Altai", R, T}, {"Autumn", R, T}, {"Canopee", R, T}, {"Cluster", R, T}, {"Honeywave", R, T},
    {"Patak", R, T}, {"Volna", R, T}, {"SafeLanding", R, V}, {"Kokkini", R, V}};
const Row kMate[] = {  // /usr/share/backgrounds/mate/nature
    {"Aqua.jpg", P, T}, {"Blinds.jpg", P, T}, {"Dune.jpg", P, T}, {"FreshFlower.jpg", P, T},
    {"Garden.jpg", P, T}, {"GreenMeadow.jpg", P, T}, {"RainDrops.jpg", P, T}, {"TwoWings.jpg", P, T},
    {"YellowFlower.jpg", P, T}, {"Storm.jpg", P, V}, {"LadyBird.jpg", P, V}, {"Wood.jpg", P, V}};
const Row kLomiri[] = {  // /usr/share/backgrounds (lomiri-wallpapers-16.04)
    {"Bridge_by_Sander_Klootwijk.jpg", P, T}, {"Picture_1A_by_freespace.jpg", P, T},
    {"Wine_by_Jakkub_Mede.jpg", P, T}, {"aitzgorri_by_Aitzol_Berasategi.jpg", P, T},
    {"analogpattern_by_Peter_Nerlich.jpg", P, T}, {"free_by_Peter_Nerlich.jpg", P, T},
    {"friends_by_Aitzol_Berasategi.jpg", P, T}, {"greentock_by_Peter_Nerlich.jpg", P, T},
    {"life_by_Aitzol_Berasategi.jpg", P, T}, {"seeding_by_Clements_Engelhardt.jpg", P, T},
    {"sunset_by_Aitzol_Berasategi.jpg", P, T}, {"umang_by_Abhishek_Mudgal.jpg", R, T},
    {"picosdeeuropa_by_Aitzol_Berasategi.jpg", P, V}, {"Dragonfly_by_Bolly.jpg", P, V},
    {"Picture_0B_by_freespace.jpg", P, V}};
const Row kEtr[] = {  // /usr/share/games/etr/terrains: photographed ground surfaces, 256x256 tiles
    {"dirt01.png", X, T}, {"floor01.png", X, T}, {"grass01.png", X, T}, {"grass02.png", X, T},
    {"mud01.png", X, T}, {"pave01.png", X, T}, {"pebbles01.png", X, T}, {"pebbles05.png", X, T},
    {"rock.png", X, T}, {"rock01.png", X, T}, {"rock02.png", X, T}, {"rock05.png", X, T},
    {"rock07.png", X, T}, {"icy_pave04.png", X, T}, {"icy_rock06.png", X, T}, {"sand01.png", X, T},
    {"floor02.png", X, V}, {"pave02.png", X, V}, {"pebbles04.png", X, V}, {"rock06.png", X, V}};

std::string stem(const std::string& n) { return fs::path(n).stem().string(); }

template <size_t N>
void add(std::vector<PhotoEntry>& out, const char* source, const char* package, const std::string& dir,
         const Row (&rows)[N], bool folder_per_entry = false, bool keep_extension = true) {
  for (const Row& r : rows) {
    const std::string path = folder_per_entry ? dir + "/" + r.name + "/contents/images"
                             : dir.empty()    ? std::string(r.name)
                                              : dir + "/" + r.name;
    out.push_back({std::string(source) + "/" + (keep_extension ? r.name : stem(r.name)), package, path, r.kind,
                   r.split});
  }
}

std::vector<PhotoEntry> build_registry() {
  std::vector<PhotoEntry> e;
  add(e, "opencv", "opencv-doc", "", kOpencv);  // relative: resolved in photo_directory() at use
  add(e, "plasma", "plasma-workspace-wallpapers", "/usr/share/wallpapers", kPlasma, true);
  add(e, "mate", "mate-backgrounds", "/usr/share/backgrounds/mate/nature", kMate, false, false);
  add(e, "lomiri", "lomiri-wallpapers-16.04", "/usr/share/backgrounds", kLomiri, false, false);
  add(e, "etr", "extremetuxracer-data", "/usr/share/games/etr/terrains", kEtr, false, false);
  return e;
}

bool is_image_name(const std::string& p) {
  std::string x = fs::path(p).extension().string();
  std::transform(x.begin(), x.end(), x.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return x == ".jpg" || x == ".jpeg" || x == ".png" || x == ".webp" || x == ".bmp" || x == ".tif" || x == ".tiff";
}

// A folder's largest image: by the WxH its name gives (Plasma's "5120x2880.png"), else by bytes.
std::string largest_in(const std::string& dir) {
  std::error_code ec;
  std::string best;
  double best_key = -1;
  for (const auto& d : fs::directory_iterator(dir, ec)) {
    if (!d.is_regular_file(ec) || !is_image_name(d.path().string())) continue;
    int w = 0, h = 0;
    double key = std::sscanf(d.path().stem().c_str(), "%dx%d", &w, &h) == 2 && w > 0 && h > 0
                     ? 1e12 + static_cast<double>(w) * h
                     : static_cast<double>(d.file_size(ec));
    // Ties broken by name so the choice does not depend on directory order.
    if (key > best_key || (key == best_key && d.path().string() < best)) best_key = key, best = d.path().string();
  }
  return best;
}

std::string entry_path(const PhotoEntry& e) {
  return fs::path(e.path).is_relative() ? photo_directory() + "/" + e.path : e.path;
}

std::string resolve_file(const PhotoEntry& e) {
  std::error_code ec;
  const std::string p = entry_path(e);
  if (fs::is_directory(p, ec)) return largest_in(p);
  return fs::is_regular_file(p, ec) ? p : std::string();
}

void notice_missing(const std::string& package, int count) {
  static std::mutex m;
  static std::set<std::string> told;
  std::lock_guard<std::mutex> l(m);
  if (!told.insert(package).second) return;
  std::fprintf(stderr, "[photos] %s: %d registry image%s not found, left out (scripts/setup.sh installs the package)\n",
               package.c_str(), count, count == 1 ? "" : "s");
}

}  // namespace

const std::vector<PhotoEntry>& photo_registry() {
  static const std::vector<PhotoEntry> r = build_registry();
  return r;
}

bool PhotoFilter::accepts(const PhotoEntry& e) const {
  if (split && e.split != *split) return false;
  return kinds.empty() || std::find(kinds.begin(), kinds.end(), e.kind) != kinds.end();
}

std::vector<PhotoSource> available_photos(const PhotoFilter& f) {
  std::vector<PhotoSource> out;
  std::map<std::string, int> missing;
  for (const PhotoEntry& e : photo_registry()) {
    if (!f.accepts(e)) continue;
    const std::string file = resolve_file(e);
    if (file.empty()) {
      ++missing[e.package];
      continue;
    }
    out.push_back({&e, e.id, file});
  }
  for (const auto& [pkg, n] : missing) notice_missing(pkg, n);
  return out;
}

std::vector<PhotoSource> resolve_photos(const std::vector<std::string>& names) {
  std::vector<PhotoSource> out;
  for (const std::string& n : names) {
    if (n == "training" || n == "validation" || n == "all") {
      PhotoFilter f;
      if (n != "all") f.split = n == "training" ? PhotoSplit::kTraining : PhotoSplit::kValidation;
      const auto a = available_photos(f);
      out.insert(out.end(), a.begin(), a.end());
      continue;
    }
    const PhotoEntry* hit = nullptr;
    for (const PhotoEntry& e : photo_registry())
      if (e.id == n || (e.package == "opencv-doc" && e.path == n)) hit = &e;
    if (hit) {
      const std::string file = resolve_file(*hit);
      if (file.empty())
        fail("photos", "'", n, "' is registry entry ", hit->id, " but ", entry_path(*hit), " is missing: install ",
             hit->package, " (scripts/setup.sh does)");
      out.push_back({hit, hit->id, file});
      continue;
    }
    std::error_code ec;
    const std::string in_dir = photo_directory() + "/" + n;
    const std::string file = fs::is_regular_file(n, ec) ? n : fs::is_regular_file(in_dir, ec) ? in_dir : "";
    if (file.empty())
      fail("photos", "'", n, "' is neither 'training', 'validation', 'all', a registry id (evnexus photos lists them), ",
           "a file in ", photo_directory(), " nor an image file");
    refuse_reserved_photo(fs::absolute(file, ec).string());
    out.push_back({nullptr, fs::path(file).filename().string(), file});
  }
  if (out.empty()) fail("photos", "no photographs available for the selection: install the packages (scripts/setup.sh)");
  return out;
}

std::vector<PhotoSource> photographs_from(const std::string& images, const std::string& flag) {
  if (images == "training" || images == "validation") {
    PhotoFilter f;
    f.split = images == "training" ? PhotoSplit::kTraining : PhotoSplit::kValidation;
    f.kinds = {PhotoKind::kPhotograph};
    return available_photos(f);
  }
  std::error_code ec;
  if (!fs::is_directory(images, ec)) fail("photos", flag, " ", images, ": not a folder (nor training / validation)");
  std::vector<std::string> files;
  for (const auto& e : fs::directory_iterator(images, ec))
    if (e.is_regular_file(ec) && is_image_name(e.path().string())) files.push_back(e.path().string());
  std::sort(files.begin(), files.end());
  if (files.empty()) fail("photos", flag, " ", images, ": no image files");
  return resolve_photos(files);
}

void refuse_reserved_photo(const std::string& path) {
  if (path.find("/skimage/data") != std::string::npos || path.find("/scikit-image/") != std::string::npos)
    fail("photos", path, ": scikit-image's bundled images are reserved for independent evaluation; "
         "they are never used for training, validation or tuning");
}

std::string photo_content_hash(const cv::Mat& g) {
  if (g.type() != CV_8UC1) fail("photos", "content hash expects an 8-bit grayscale image, got type ", g.type());
  Sha1 h;
  const int32_t dims[2] = {g.cols, g.rows};
  h.update(dims, sizeof dims);
  for (int y = 0; y < g.rows; ++y) h.update(g.ptr<uint8_t>(y), static_cast<size_t>(g.cols));
  return h.hex();
}

cv::Mat load_working_gray(const PhotoSource& s, int max_side) {
  if (max_side < 16) fail("photos", "working size ", max_side, " too small (expected >= 16)");
  refuse_reserved_photo(s.file);
  struct stat st {};
  if (::stat(s.file.c_str(), &st) != 0) fail("photos", s.file, ": cannot stat (missing?)");
  // The cache key covers the source's identity and the size, so a package upgrade re-derives.
  const std::string key = sha1_hex(s.file + "|" + std::to_string(st.st_size) + "|" +
                                   std::to_string(static_cast<long long>(st.st_mtime)) + "|" + std::to_string(max_side));
  std::string safe = s.id;
  for (char& c : safe)
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '.' && c != '-') c = '_';
  const std::string cached = photo_cache_directory() + "/" + safe + "-" + key.substr(0, 16) + ".png";
  std::error_code ec;
  if (fs::is_regular_file(cached, ec)) {
    // A damaged cache file is re-derived rather than trusted.
    try {
      cv::Mat g = geometry::read_image_mat(cached, ImageRead::kUnchanged);
      if (g.type() == CV_8UC1 && std::max(g.cols, g.rows) <= max_side) return g;
    } catch (const std::exception&) {
    }
  }
  cv::Mat g = geometry::read_image_mat(s.file, ImageRead::kGray);
  if (std::max(g.cols, g.rows) > max_side) {
    const double sc = static_cast<double>(max_side) / std::max(g.cols, g.rows);
    cv::Mat r;
    cv::resize(g, r, cv::Size(std::max(1, static_cast<int>(g.cols * sc)), std::max(1, static_cast<int>(g.rows * sc))), 0,
               0, cv::INTER_AREA);
    g = r;
  }
  const std::vector<uint8_t> png = geometry::encode_png(g);
  try {
    fs::create_directories(photo_cache_directory());
    write_file_atomic(cached, png.data(), png.size());
  } catch (const std::exception& e) {  // an unwritable cache costs time, not correctness
    static std::once_flag once;
    std::call_once(once, [&] { std::fprintf(stderr, "[photos] not caching (%s)\n", e.what()); });
  }
  return g;
}

geometry::Texture load_texture(const PhotoSource& s, int max_side) {
  const cv::Mat g = load_working_gray(s, max_side);
  return geometry::Texture::from_gray8(s.id, g.cols, g.rows, g.data, g.step[0]);
}

std::vector<geometry::Texture> load_textures(const std::vector<PhotoSource>& s, int max_side) {
  std::vector<geometry::Texture> t;
  t.reserve(s.size());
  for (const PhotoSource& p : s) t.push_back(load_texture(p, max_side));
  return t;
}

}  // namespace evn::train
