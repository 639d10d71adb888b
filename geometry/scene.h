#pragma once
// Piecewise-planar 3-D scenes textured with photographs, rendered exactly by ray-plane
// intersection through any Camera model (pinhole, radtan, KB4) with anti-aliasing (supersampling
// plus trilinear mip-mapped texture lookups). World frame: metres, y down (as the cameras).
// Intensities are linear (photo sRGB values decoded with gamma 2.2), in [0, 1].
#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "core/rng.h"
#include "geometry/camera.h"
#include "geometry/trajectory.h"

namespace evn::geometry {

// A grayscale texture with its mip pyramid (level k is 2^k times smaller, 2x2 box filtered).
// Texel (i, j) covers [i, i + 1) x [j, j + 1) in level-0 texel units.
class Texture {
 public:
  Texture() = default;
  Texture(std::string name, int width, int height, std::vector<float> linear);
  // Loads a photograph (any format OpenCV reads) as grayscale, decoding sRGB-ish gamma 2.2;
  // longer side limited to max_side by area resampling. Throws naming the file.
  static Texture load(const std::string& path, int max_side = 1024);
  // From 8-bit grayscale rows `stride` bytes apart, decoded with the same gamma 2.2.
  static Texture from_gray8(std::string name, int width, int height, const uint8_t* data, size_t stride);
  // Bilinear at level floor(lod) and floor(lod) + 1, blended (trilinear). (s, t) in level-0 texel
  // units, clamped at the edges.
  float sample(double s, double t, double lod) const;
  int width() const { return w_.empty() ? 0 : w_[0]; }
  int height() const { return h_.empty() ? 0 : h_[0]; }
  const std::string& name() const { return name_; }
  int levels() const { return static_cast<int>(w_.size()); }

 private:
  float bilinear(int level, float s, float t) const;
  std::string name_;
  std::vector<int> w_, h_;
  std::vector<std::vector<float>> lv_;
  std::vector<float> scale_;  // 2^-level
};

// A textured rectangle: X(a, b) = origin + a * u + b * v for a, b in [0, 1], u orthogonal to v.
// The texture is tiled (mirrored) repeat_u x repeat_v times over it; `gain` scales its intensity.
struct TexturedPlane {
  Eigen::Vector3d origin, u, v;
  int texture = 0;
  double repeat_u = 1, repeat_v = 1, gain = 1;
  std::string role;  // "wall", "floor", "ceiling", "object" (for reports)
};

struct RoomOptions {
  double depth_min = 4, depth_max = 7;   // back wall distance from the origin (metres, +z)
  double half_width = 3, half_height = 1.6;
  int objects = 4;                       // foreground planes
  double object_depth_min = 1.6, object_depth_max = 3.2, object_size_min = 0.5, object_size_max = 1.2;
  double background = 0.1;               // intensity of rays that hit nothing
  void check() const;
};

struct Scene {
  std::vector<Texture> textures;
  std::vector<TexturedPlane> planes;
  double background = 0.1;
  // Lighting: intensity = gain * (ambient + (1 - ambient) * texture). Diffuse inter-reflection
  // keeps real dark surfaces off black, which bounds log contrast (and the event rate) as in the
  // real world.
  double ambient = 0.12;
  // A room (back wall, side walls, floor, ceiling) plus foreground planes at varied depths and
  // orientations, each given a random texture from `textures`. The camera box of a trajectory near
  // the origin looking along +z sees it with parallax and occlusion.
  static Scene room(std::vector<Texture> textures, const RoomOptions& o, Rng& rng);
  // Per-plane quantities the ray loop needs, computed once per render.
  struct Prepared {
    Eigen::Vector3d o, n, nu, uu, vv;  // origin, normal u x v, unit normal, u / |u|^2, v / |v|^2
    double on = 0, texel = 0;          // o . n; texel size in metres
  };
  std::vector<Prepared> prepare() const;
  // Nearest intersection of the ray p + lambda d (lambda > 0): plane index or -1, and lambda.
  int intersect(const std::vector<Prepared>& pp, const Eigen::Vector3d& p, const Eigen::Vector3d& d,
                double* lambda) const;
  // Intensity of the ray, with the texture level chosen from the pixel footprint `pixel_angle`
  // (radians per sample); d need not be unit.
  float shade(const std::vector<Prepared>& pp, const Eigen::Vector3d& p, const Eigen::Vector3d& d,
              double pixel_angle) const;
};

struct RenderOptions {
  int supersample = 2;  // s x s rays per pixel (1 = pixel centres only)
  void check() const;
};

// Precomputes the camera's ray bearings (distortion included) once; render() is then parallel over
// rows and deterministic. Pixel (u, v) is centred at integer coordinates (camera.h).
class Renderer {
 public:
  Renderer(const Camera& cam, const RenderOptions& o);
  // image: H*W linear intensities; depth (optional): z-depth in metres of the pixel-centre ray in
  // the camera frame, 0 where the ray hits nothing or the pixel cannot be unprojected.
  void render(const Scene& scene, const Pose& T_world_cam, float* image, float* depth = nullptr) const;
  const Camera& camera() const { return cam_; }

 private:
  Camera cam_;
  RenderOptions o_;
  std::vector<Eigen::Vector3f> bearings_;   // [H * W * s * s], unit, camera frame; NaN if invalid
  std::vector<Eigen::Vector3f> centres_;    // [H * W] pixel-centre bearings for depth
  double pixel_angle_ = 0;
};

}  // namespace evn::geometry
