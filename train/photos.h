#pragma once
// The photo registry: every real image EvNexus trains or validates on, from Debian packages under
// free licences (README "Data"), in one list. Each entry names its package, its path, its kind and
// its split; the split is fixed here so that no photograph is ever seen by both training and
// validation. Images are used as 8-bit grayscale at a working size (longer side <= 1024 px),
// downscaled once from the largest size the package offers and cached as PNG.
// scikit-image's bundled images are reserved for independent evaluation and refused here.
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "geometry/scene.h"

namespace evn::train {

enum class PhotoKind { kPhotograph, kRender, kTexture };  // camera photo / drawn or rendered art / tileable surface
enum class PhotoSplit { kTraining, kValidation };
const char* photo_kind_name(PhotoKind k);
const char* photo_split_name(PhotoSplit s);

struct PhotoEntry {
  std::string id;       // "<source>/<name>", unique: "plasma/Path", "opencv/graf1.png"
  std::string package;  // the Debian package that ships it
  std::string path;     // a file, or a folder whose largest image (by WxH in the file name, else bytes) is
                        // used; relative (opencv-doc's) means inside photo_directory()
  PhotoKind kind;
  PhotoSplit split;
};

// The one list (opencv-doc, plasma-workspace-wallpapers, mate-backgrounds, lomiri-wallpapers-16.04,
// extremetuxracer-data). opencv-doc entries live in photo_directory(), so $EVN_PHOTO_DIR moves them.
const std::vector<PhotoEntry>& photo_registry();
std::string photo_directory();  // $EVN_PHOTO_DIR, else /usr/share/doc/opencv-doc/examples/data
// The cache of working-size images: $EVN_CACHE_DIR/photos, else $XDG_CACHE_HOME/evnexus/photos,
// else $HOME/.cache/evnexus/photos.
std::string photo_cache_directory();

constexpr int kPhotoWorkingSide = 1024;

// Which entries to use. Empty kinds: every kind.
struct PhotoFilter {
  std::optional<PhotoSplit> split;  // nullopt: both
  std::vector<PhotoKind> kinds;
  bool accepts(const PhotoEntry& e) const;
};

// A registry entry resolved on this machine: the file actually read.
struct PhotoSource {
  const PhotoEntry* entry = nullptr;  // null for a user-supplied file
  std::string id, file;
};

// The entries the filter accepts whose files are present. A package that is not installed (or a
// file it no longer ships) shrinks the list with one stderr notice per package per process.
std::vector<PhotoSource> available_photos(const PhotoFilter& f);

// Resolves user names (the simulator's --textures list): "training", "validation", "all" (every
// kind of that split), a registry id, an opencv-doc file name (the old names, in photo_directory()),
// or a path to any image file. Throws naming the first name that resolves to nothing.
std::vector<PhotoSource> resolve_photos(const std::vector<std::string>& names);

// An --images argument: "training" / "validation" (the registry's photographs of that split), or a
// folder of images (sorted by name, so the same folder gives the same order). Errors name `flag`.
std::vector<PhotoSource> photographs_from(const std::string& images, const std::string& flag);

// The working-size 8-bit grayscale image, from the cache when it holds this source at this size
// (keyed by path, size and mtime), else decoded, area-downscaled, cached atomically and returned.
// Throws naming the file when it cannot be decoded; refuses scikit-image's reserved images.
cv::Mat load_working_gray(const PhotoSource& s, int max_side = kPhotoWorkingSide);
geometry::Texture load_texture(const PhotoSource& s, int max_side = kPhotoWorkingSide);
std::vector<geometry::Texture> load_textures(const std::vector<PhotoSource>& s, int max_side = kPhotoWorkingSide);

// SHA-1 of the working image's size and pixels: the content identity the split test compares.
std::string photo_content_hash(const cv::Mat& gray);

// Throws when a path lies in scikit-image's bundled data (reserved for independent evaluation).
void refuse_reserved_photo(const std::string& path);

}  // namespace evn::train
