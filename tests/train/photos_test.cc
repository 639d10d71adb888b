// The photo registry: split rules on the list itself; on the installed packages, no image (by
// content hash, and by a downscaled near-duplicate check) on both sides of the split; the working-
// size cache round trip; missing packages shrinking the list; scikit-image's images refused.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>

#include "train/photos.h"

using namespace evn;
using namespace evn::train;
namespace fs = std::filesystem;

namespace {

// Sets an environment variable for one scope.
struct ScopedEnv {
  std::string name, old;
  bool had;
  ScopedEnv(const char* n, const std::string& v) : name(n) {
    const char* o = std::getenv(n);
    had = o != nullptr;
    if (had) old = o;
    setenv(n, v.c_str(), 1);
  }
  ~ScopedEnv() { had ? setenv(name.c_str(), old.c_str(), 1) : unsetenv(name.c_str()); }
};

std::string temp_dir(const std::string& tag) {
  const fs::path d = fs::temp_directory_path() / ("evn_photos_" + tag + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d.string();
}

}  // namespace

TEST(PhotoRegistry, SplitHoldsAFifthOfThePhotographsAndCoversEveryPackage) {
  const auto& r = photo_registry();
  std::set<std::string> ids;
  std::map<std::string, int> val, train, photos, val_photos;
  for (const PhotoEntry& e : r) {
    EXPECT_TRUE(ids.insert(e.id).second) << "duplicate id " << e.id;
    (e.split == PhotoSplit::kValidation ? val : train)[e.package]++;
    if (e.kind == PhotoKind::kPhotograph) {
      photos[e.package]++;
      if (e.split == PhotoSplit::kValidation) val_photos[e.package]++;
    }
  }
  int np = 0, nv = 0;
  for (const auto& [pkg, n] : photos) np += n, nv += val_photos[pkg];
  EXPECT_GE(5 * nv, np) << nv << " validation photographs of " << np;
  EXPECT_GE(np, 60) << "the registry should offer far more than opencv-doc's 26";
  for (const auto& [pkg, n] : train) {
    EXPECT_GT(val[pkg], 0) << pkg << " has no validation entry";
    if (photos.count(pkg)) {
      EXPECT_GT(val_photos[pkg], 0) << pkg << " has no validation photograph";
    }
  }
  for (const auto& [pkg, n] : val) EXPECT_GT(train[pkg], 0) << pkg << " has no training entry";
}

TEST(PhotoRegistry, NoImageOnBothSidesOfTheSplit) {
  const std::string cache = temp_dir("split");
  ScopedEnv env("EVN_CACHE_DIR", cache);
  const std::vector<PhotoSource> a = available_photos({});
  if (a.size() < 2) GTEST_SKIP() << "photo packages not installed (scripts/setup.sh installs them)";
  std::map<std::string, std::string> hash_to_id;
  struct Thumb {
    std::string id;
    PhotoSplit split;
    cv::Mat t;
  };
  std::vector<Thumb> thumbs;
  for (const PhotoSource& s : a) {
    const cv::Mat g = load_working_gray(s);
    EXPECT_LE(std::max(g.cols, g.rows), kPhotoWorkingSide) << s.id;
    const std::string h = photo_content_hash(g);
    const auto [it, fresh] = hash_to_id.emplace(h, s.id);
    EXPECT_TRUE(fresh) << s.id << " and " << it->second << " are the same image";
    // Near duplicates (another size or crop of the same picture): 32x32 zero-mean thumbnails.
    cv::Mat t;
    cv::resize(g, t, cv::Size(32, 32), 0, 0, cv::INTER_AREA);
    t.convertTo(t, CV_64F);
    t -= cv::mean(t)[0];
    const double n = cv::norm(t);
    if (n > 0) t /= n;
    thumbs.push_back({s.id, s.entry->split, t});
  }
  for (size_t i = 0; i < thumbs.size(); ++i)
    for (size_t j = i + 1; j < thumbs.size(); ++j) {
      if (thumbs[i].split == thumbs[j].split) continue;
      EXPECT_LT(thumbs[i].t.dot(thumbs[j].t), 0.97) << thumbs[i].id << " ~ " << thumbs[j].id;
    }
  fs::remove_all(cache);
}

TEST(PhotoRegistry, LargestSizeOfAFolderIsUsed) {
  int checked = 0;
  for (const PhotoSource& s : available_photos({})) {
    if (s.entry->package != "plasma-workspace-wallpapers") continue;
    int w = 0, h = 0;
    ASSERT_EQ(std::sscanf(fs::path(s.file).stem().c_str(), "%dx%d", &w, &h), 2) << s.file;
    for (const auto& d : fs::directory_iterator(fs::path(s.file).parent_path())) {
      int w2 = 0, h2 = 0;
      if (std::sscanf(d.path().stem().c_str(), "%dx%d", &w2, &h2) == 2) {
        EXPECT_LE(int64_t{w2} * h2, int64_t{w} * h) << d.path();
      }
    }
    ++checked;
  }
  if (!checked) GTEST_SKIP() << "plasma-workspace-wallpapers not installed";
}

TEST(PhotoRegistry, WorkingImageIsDownscaledOnceAndCached) {
  const std::string dir = temp_dir("cache"), cache = dir + "/cache";
  ScopedEnv env("EVN_CACHE_DIR", cache);
  cv::Mat big(900, 2000, CV_8UC1);
  cv::randu(big, 0, 256);
  const std::string file = dir + "/big.png";
  ASSERT_TRUE(cv::imwrite(file, big));
  const std::vector<PhotoSource> s = resolve_photos({file});
  ASSERT_EQ(s.size(), 1u);
  const cv::Mat a = load_working_gray(s[0], 500);
  EXPECT_EQ(a.cols, 500);
  EXPECT_EQ(a.rows, 225);
  cv::Mat ref;
  cv::resize(big, ref, cv::Size(500, 225), 0, 0, cv::INTER_AREA);
  EXPECT_EQ(cv::norm(a, ref, cv::NORM_INF), 0.0);
  std::vector<fs::path> files;
  for (const auto& d : fs::directory_iterator(cache + "/photos")) files.push_back(d.path());
  ASSERT_EQ(files.size(), 1u) << "one cached working image";
  const cv::Mat b = load_working_gray(s[0], 500);  // from the cache
  EXPECT_EQ(photo_content_hash(a), photo_content_hash(b));
  {  // a damaged cache file is re-derived, not trusted
    std::ofstream(files[0], std::ios::binary | std::ios::trunc) << "not a png";
  }
  EXPECT_EQ(photo_content_hash(load_working_gray(s[0], 500)), photo_content_hash(a));
  // Another working size is another cache entry.
  EXPECT_EQ(load_working_gray(s[0], 1000).cols, 1000);
  const geometry::Texture t = load_texture(s[0], 500);
  EXPECT_EQ(t.width(), 500);
  EXPECT_EQ(t.name(), "big.png");
  fs::remove_all(dir);
}

TEST(PhotoRegistry, MissingPackageShrinksTheListWithoutFailing) {
  const std::string dir = temp_dir("missing");
  ScopedEnv env("EVN_PHOTO_DIR", dir);  // opencv-doc's photographs are looked up here: none present
  PhotoFilter f;
  f.split = PhotoSplit::kValidation;
  for (const PhotoSource& s : available_photos(f)) EXPECT_NE(s.entry->package, "opencv-doc") << s.id;
  try {
    resolve_photos({"graf1.png"});
    FAIL() << "expected a throw";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("opencv-doc"), std::string::npos) << e.what();
  }
  // EVN_PHOTO_DIR keeps working as the folder of opencv-doc's photographs.
  cv::Mat m(40, 60, CV_8UC1, cv::Scalar(7));
  ASSERT_TRUE(cv::imwrite(dir + "/graf1.png", m));
  const auto r = resolve_photos({"graf1.png", "opencv/graf1.png"});
  ASSERT_EQ(r.size(), 2u);
  EXPECT_EQ(r[0].id, "opencv/graf1.png");
  EXPECT_EQ(r[0].entry->split, PhotoSplit::kValidation);
  EXPECT_EQ(r[0].file, dir + "/graf1.png");
  fs::remove_all(dir);
}

TEST(PhotoRegistry, UnknownNamesAndReservedImagesAreRefused) {
  EXPECT_THROW(resolve_photos({"no-such-photo-xyz.jpg"}), std::exception);
  EXPECT_THROW(refuse_reserved_photo("/usr/lib/python3/dist-packages/skimage/data/camera.png"), std::exception);
  EXPECT_NO_THROW(refuse_reserved_photo("/usr/share/backgrounds/mate/nature/Storm.jpg"));
  const std::string dir = temp_dir("reserved") + "/skimage/data";
  fs::create_directories(dir);
  ASSERT_TRUE(cv::imwrite(dir + "/camera.png", cv::Mat(8, 8, CV_8UC1, cv::Scalar(1))));
  EXPECT_THROW(resolve_photos({dir + "/camera.png"}), std::exception);
  fs::remove_all(fs::path(dir).parent_path().parent_path());
}
