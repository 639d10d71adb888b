#include "geometry/scene.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "core/parallel.h"
#include "geometry/image_mat.h"

namespace evn::geometry {

Texture::Texture(std::string name, int width, int height, std::vector<float> linear) : name_(std::move(name)) {
  if (width <= 0 || height <= 0 || linear.size() != static_cast<size_t>(width) * height)
    fail("texture", name_, ": ", linear.size(), " values for a ", width, "x", height, " texture");
  w_.push_back(width);
  h_.push_back(height);
  lv_.push_back(std::move(linear));
  while (w_.back() > 1 || h_.back() > 1) {
    const int pw = w_.back(), ph = h_.back(), nw = std::max(1, pw / 2), nh = std::max(1, ph / 2);
    const std::vector<float>& p = lv_.back();
    std::vector<float> n(static_cast<size_t>(nw) * nh);
    for (int y = 0; y < nh; ++y)
      for (int x = 0; x < nw; ++x) {
        const int x0 = std::min(2 * x, pw - 1), x1 = std::min(2 * x + 1, pw - 1);
        const int y0 = std::min(2 * y, ph - 1), y1 = std::min(2 * y + 1, ph - 1);
        n[static_cast<size_t>(y) * nw + x] = 0.25f * (p[static_cast<size_t>(y0) * pw + x0] + p[static_cast<size_t>(y0) * pw + x1] +
                                                     p[static_cast<size_t>(y1) * pw + x0] + p[static_cast<size_t>(y1) * pw + x1]);
      }
    w_.push_back(nw);
    h_.push_back(nh);
    lv_.push_back(std::move(n));
  }
  for (size_t l = 0; l < lv_.size(); ++l) scale_.push_back(std::ldexp(1.f, -static_cast<int>(l)));
}

Texture Texture::load(const std::string& path, int max_side) {
  cv::Mat g = read_image_mat(path, ImageRead::kGray);
  if (std::max(g.cols, g.rows) > max_side) {
    const double s = static_cast<double>(max_side) / std::max(g.cols, g.rows);
    cv::Mat r;
    cv::resize(g, r, cv::Size(std::max(1, static_cast<int>(g.cols * s)), std::max(1, static_cast<int>(g.rows * s))), 0, 0,
               cv::INTER_AREA);
    g = r;
  }
  const size_t slash = path.find_last_of('/');
  return from_gray8(slash == std::string::npos ? path : path.substr(slash + 1), g.cols, g.rows, g.data, g.step[0]);
}

Texture Texture::from_gray8(std::string name, int width, int height, const uint8_t* data, size_t stride) {
  float lut[256];
  for (int i = 0; i < 256; ++i) lut[i] = static_cast<float>(std::pow(i / 255.0, 2.2));
  std::vector<float> v(static_cast<size_t>(width) * height);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) v[static_cast<size_t>(y) * width + x] = lut[data[static_cast<size_t>(y) * stride + x]];
  return Texture(std::move(name), width, height, std::move(v));
}

// Bilinear at one level with clamped edges; float math (texture coordinates stay below 2^20).
float Texture::bilinear(int l, float s, float t) const {
  const size_t L = static_cast<size_t>(l);
  const int w = w_[L], h = h_[L];
  const float* d = lv_[L].data();
  const float sc = scale_[L];
  const float x = s * sc - 0.5f, y = t * sc - 0.5f;
  const float fx0 = std::floor(x), fy0 = std::floor(y);
  const float ax = x - fx0, ay = y - fy0;
  const int xi = static_cast<int>(fx0), yi = static_cast<int>(fy0);
  const int x0 = std::clamp(xi, 0, w - 1), x1 = std::clamp(xi + 1, 0, w - 1);
  const int y0 = std::clamp(yi, 0, h - 1), y1 = std::clamp(yi + 1, 0, h - 1);
  const float* r0 = d + static_cast<size_t>(y0) * w;
  const float* r1 = d + static_cast<size_t>(y1) * w;
  return (1 - ay) * ((1 - ax) * r0[x0] + ax * r0[x1]) + ay * ((1 - ax) * r1[x0] + ax * r1[x1]);
}

float Texture::sample(double s, double t, double lod) const {
  if (lv_.empty()) return 0.f;
  lod = std::clamp(lod, 0.0, static_cast<double>(levels() - 1));
  const int l0 = static_cast<int>(lod);
  const float f = static_cast<float>(lod - l0);
  const float v0 = bilinear(l0, static_cast<float>(s), static_cast<float>(t));
  if (f <= 0 || l0 + 1 >= levels()) return v0;
  return (1 - f) * v0 + f * bilinear(l0 + 1, static_cast<float>(s), static_cast<float>(t));
}

void RoomOptions::check() const {
  if (!(depth_min > 0 && depth_max >= depth_min && half_width > 0 && half_height > 0 && objects >= 0 &&
        object_depth_min > 0 && object_depth_max >= object_depth_min && object_size_min > 0 &&
        object_size_max >= object_size_min && background >= 0 && background <= 1))
    fail("scene", "invalid room options (depths ", depth_min, "..", depth_max, ", half size ", half_width, "x",
         half_height, ", objects ", objects, ")");
}

void RenderOptions::check() const {
  if (supersample < 1 || supersample > 8) fail("render", "supersample ", supersample, " outside 1..8");
}

Scene Scene::room(std::vector<Texture> textures, const RoomOptions& o, Rng& rng) {
  o.check();
  if (textures.empty()) fail("scene", "a room needs at least one texture");
  Scene s;
  s.textures = std::move(textures);
  s.background = o.background;
  const double D = rng.uniform(o.depth_min, o.depth_max), hw = o.half_width, hh = o.half_height, zb = -2.0;
  auto tex = [&] { return static_cast<int>(rng.below(s.textures.size())); };
  // About 100 texels per metre: photos of ~500-1000 px are tiled over the large walls.
  auto add = [&](Eigen::Vector3d origin, Eigen::Vector3d u, Eigen::Vector3d v, const char* role) {
    TexturedPlane p;
    p.origin = origin;
    p.u = u;
    p.v = v;
    p.texture = tex();
    const Texture& t = s.textures[static_cast<size_t>(p.texture)];
    p.repeat_u = std::max(1.0, std::round(u.norm() * 100 / t.width()));
    p.repeat_v = std::max(1.0, std::round(v.norm() * 100 / t.height()));
    p.gain = rng.uniform(0.6, 1.2);
    p.role = role;
    s.planes.push_back(p);
  };
  add({-hw, -hh, D}, {2 * hw, 0, 0}, {0, 2 * hh, 0}, "wall");           // back wall
  add({-hw, -hh, zb}, {0, 0, D - zb}, {0, 2 * hh, 0}, "wall");          // left
  add({hw, -hh, D}, {0, 0, zb - D}, {0, 2 * hh, 0}, "wall");            // right
  add({-hw, hh, zb}, {2 * hw, 0, 0}, {0, 0, D - zb}, "floor");
  add({-hw, -hh, D}, {2 * hw, 0, 0}, {0, 0, zb - D}, "ceiling");
  add({hw, -hh, zb}, {-2 * hw, 0, 0}, {0, 2 * hh, 0}, "wall");          // behind the start
  for (int k = 0; k < o.objects; ++k) {
    const Eigen::Vector3d c(rng.uniform(-0.45, 0.45) * hw, rng.uniform(-0.4, 0.4) * hh,
                            rng.uniform(o.object_depth_min, o.object_depth_max));
    const Eigen::Matrix3d R = (Eigen::AngleAxisd(rng.uniform(-0.7, 0.7), Eigen::Vector3d::UnitY()) *
                               Eigen::AngleAxisd(rng.uniform(-0.35, 0.35), Eigen::Vector3d::UnitX()) *
                               Eigen::AngleAxisd(rng.uniform(-0.3, 0.3), Eigen::Vector3d::UnitZ()))
                                  .toRotationMatrix();
    const int ti = tex();
    const Texture& t = s.textures[static_cast<size_t>(ti)];
    const double w = rng.uniform(o.object_size_min, o.object_size_max);
    const double h = std::clamp(w * t.height() / std::max(1, t.width()), o.object_size_min, 1.5 * o.object_size_max);
    TexturedPlane p;
    p.u = R * Eigen::Vector3d(w, 0, 0);
    p.v = R * Eigen::Vector3d(0, h, 0);
    p.origin = c - 0.5 * p.u - 0.5 * p.v;
    p.texture = ti;
    p.gain = rng.uniform(0.7, 1.3);
    p.role = "object";
    s.planes.push_back(p);
  }
  return s;
}

std::vector<Scene::Prepared> Scene::prepare() const {
  std::vector<Prepared> pp(planes.size());
  for (size_t k = 0; k < planes.size(); ++k) {
    const TexturedPlane& q = planes[k];
    if (q.texture < 0 || q.texture >= static_cast<int>(textures.size()))
      fail("scene", "plane ", k, " names texture ", q.texture, " of ", textures.size());
    Prepared& r = pp[k];
    r.o = q.origin;
    r.n = q.u.cross(q.v);
    if (!(r.n.norm() > 0) || std::abs(q.u.dot(q.v)) > 1e-9 * q.u.norm() * q.v.norm())
      fail("scene", "plane ", k, " needs orthogonal, non-zero u and v");
    r.nu = r.n.normalized();
    r.uu = q.u / q.u.squaredNorm();
    r.vv = q.v / q.v.squaredNorm();
    r.on = r.o.dot(r.n);
    const Texture& t = textures[static_cast<size_t>(q.texture)];
    r.texel = std::sqrt(q.u.norm() / (q.repeat_u * t.width()) * q.v.norm() / (q.repeat_v * t.height()));
  }
  return pp;
}

int Scene::intersect(const std::vector<Prepared>& pp, const Eigen::Vector3d& p, const Eigen::Vector3d& d,
                     double* lambda) const {
  int best = -1;
  double bl = std::numeric_limits<double>::infinity();
  for (size_t k = 0; k < pp.size(); ++k) {
    const Prepared& q = pp[k];
    const double den = d.dot(q.n);
    if (std::abs(den) < 1e-15) continue;
    const double l = (q.on - p.dot(q.n)) / den;
    if (!(l > 1e-6) || l >= bl) continue;
    const Eigen::Vector3d X = p + l * d - q.o;
    const double a = X.dot(q.uu), b = X.dot(q.vv);
    if (a < 0 || a > 1 || b < 0 || b > 1) continue;
    best = static_cast<int>(k);
    bl = l;
  }
  if (lambda) *lambda = bl;
  return best;
}

namespace {
double mirror(double x) {  // mirrored repeat of [0, 1]
  const double m = x - 2.0 * std::floor(0.5 * x);
  return m <= 1 ? m : 2 - m;
}

// log2 for mip selection: exponent plus a quadratic fit of log2 on the mantissa [1, 2) (error
// < 0.01 level), far cheaper than libm; exact at powers of two.
double fast_log2(double v) {
  int e;
  const double m = 2 * std::frexp(v, &e);  // [1, 2)
  return (e - 1) + (m - 1) * (1.3466 - 0.3466 * (m - 1));
}
}  // namespace

float Scene::shade(const std::vector<Prepared>& pp, const Eigen::Vector3d& p, const Eigen::Vector3d& d,
                   double pixel_angle) const {
  double l;
  const int k = intersect(pp, p, d, &l);
  if (k < 0) return static_cast<float>(background);
  const TexturedPlane& q = planes[static_cast<size_t>(k)];
  const Prepared& r = pp[static_cast<size_t>(k)];
  const Texture& t = textures[static_cast<size_t>(q.texture)];
  const Eigen::Vector3d X = p + l * d - r.o;
  const double s = mirror(X.dot(r.uu) * q.repeat_u) * t.width(), tt = mirror(X.dot(r.vv) * q.repeat_v) * t.height();
  // Footprint of one sample on the plane (metres), over the texel size: the mip level.
  const double dn = d.norm();
  const double cosang = std::max(0.05, std::abs(d.dot(r.nu)) / dn);
  const double foot = l * dn * pixel_angle / std::sqrt(cosang);
  const double ratio = foot / r.texel;
  const double lod = ratio > 1 ? fast_log2(ratio) : 0.0;
  const double albedo = t.sample(s, tt, lod);
  return static_cast<float>(std::clamp(q.gain * (ambient + (1 - ambient) * albedo), 0.0, 1.0));
}

Renderer::Renderer(const Camera& cam, const RenderOptions& o) : cam_(cam), o_(o) {
  cam_.check();
  o_.check();
  const int W = cam_.width, H = cam_.height, S = o_.supersample;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  bearings_.assign(static_cast<size_t>(W) * H * S * S, Eigen::Vector3f(nan, nan, nan));
  centres_.assign(static_cast<size_t>(W) * H, Eigen::Vector3f(nan, nan, nan));
  parallel_for(0, H, 1, [&](int64_t y0, int64_t y1) {
    for (int64_t y = y0; y < y1; ++y)
      for (int x = 0; x < W; ++x) {
        Eigen::Vector3d b;
        if (cam_.unproject(Eigen::Vector2d(x, static_cast<double>(y)), &b)) centres_[static_cast<size_t>(y) * W + x] = b.cast<float>();
        for (int j = 0; j < S; ++j)
          for (int i = 0; i < S; ++i) {
            const Eigen::Vector2d px(x + (i + 0.5) / S - 0.5, static_cast<double>(y) + (j + 0.5) / S - 0.5);
            if (cam_.unproject(px, &b))
              bearings_[((static_cast<size_t>(y) * W + x) * S + j) * S + i] = b.cast<float>();
          }
      }
  });
  pixel_angle_ = 1.0 / (std::max(cam_.fx, cam_.fy) * S);
}

void Renderer::render(const Scene& scene, const Pose& T, float* image, float* depth) const {
  const int W = cam_.width, H = cam_.height, S = o_.supersample;
  const Eigen::Matrix3d R = T.R();
  const std::vector<Scene::Prepared> pp = scene.prepare();
  parallel_for(0, H, 1, [&](int64_t y0, int64_t y1) {
    for (int64_t y = y0; y < y1; ++y)
      for (int x = 0; x < W; ++x) {
        const size_t pix = static_cast<size_t>(y) * W + x;
        double acc = 0;
        int n = 0;
        for (int k = 0; k < S * S; ++k) {
          const Eigen::Vector3f& b = bearings_[pix * S * S + k];
          if (std::isnan(b.x())) continue;
          acc += scene.shade(pp, T.p, R * b.cast<double>(), pixel_angle_);
          ++n;
        }
        image[pix] = n ? static_cast<float>(acc / n) : static_cast<float>(scene.background);
        if (depth) {
          const Eigen::Vector3f& c = centres_[pix];
          double l = 0;
          if (!std::isnan(c.x()) && scene.intersect(pp, T.p, R * c.cast<double>(), &l) >= 0)
            depth[pix] = static_cast<float>(l * c.z());
          else depth[pix] = 0.f;
        }
      }
  });
}

}  // namespace evn::geometry
