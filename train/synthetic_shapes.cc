#include "train/synthetic_shapes.h"

#include <algorithm>
#include <numeric>
#include <Eigen/Geometry>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "core/error.h"

namespace evn::train {

namespace {

using V2 = Eigen::Vector2d;
constexpr int kScale = 2;     // drawn at 2x, then area-downscaled (anti-aliasing)
constexpr int kShift = 4;     // OpenCV sub-pixel drawing: coordinates in 1/16 px
constexpr double kMinContrast = 30;  // grey levels between a shape and the mean background

cv::Point fx(const V2& p) {  // to OpenCV's fixed point
  return {static_cast<int>(std::lround(p.x() * (1 << kShift))), static_cast<int>(std::lround(p.y() * (1 << kShift)))};
}

// A colour at least kMinContrast from `bg`.
double contrasting(Rng& rng, double bg) {
  for (;;) {
    const double c = rng.uniform(0, 255);
    if (std::abs(c - bg) >= kMinContrast) return c;
  }
}

struct Canvas {
  cv::Mat img;  // CV_32F, drawn at kScale
  double bg = 128;
  int w() const { return img.cols; }
  int h() const { return img.rows; }
  double min_dim() const { return std::min(img.cols, img.rows); }
  V2 random_point(Rng& rng, double margin = 0) const {
    return {rng.uniform(margin, w() - 1 - margin), rng.uniform(margin, h() - 1 - margin)};
  }
};

// Textured background: a base level, low-frequency noise and a few soft blobs.
Canvas background(int W, int H, Rng& rng) {
  Canvas c;
  c.img = cv::Mat(H, W, CV_32F);
  const double base = rng.uniform(20, 235), amp = rng.uniform(0, 45);
  const int gw = 3 + static_cast<int>(rng.below(8)), gh = 3 + static_cast<int>(rng.below(6));
  cv::Mat grid(gh, gw, CV_32F);
  for (int y = 0; y < gh; ++y)
    for (int x = 0; x < gw; ++x) grid.at<float>(y, x) = static_cast<float>(base + amp * (2 * rng.uniform() - 1));
  cv::resize(grid, c.img, c.img.size(), 0, 0, cv::INTER_CUBIC);
  const int blobs = static_cast<int>(rng.below(4));
  for (int b = 0; b < blobs; ++b) {
    cv::Mat m = cv::Mat::zeros(H, W, CV_32F);
    const V2 p = c.random_point(rng);
    cv::circle(m, fx(p), static_cast<int>(rng.uniform(0.1, 0.4) * std::min(W, H) * (1 << kShift)),
               cv::Scalar(rng.uniform(-40, 40)), cv::FILLED, cv::LINE_AA, kShift);
    cv::GaussianBlur(m, m, cv::Size(0, 0), 0.08 * std::min(W, H));
    c.img += m;
  }
  cv::min(cv::max(c.img, 0.0), 255.0, c.img);
  c.bg = cv::mean(c.img)[0];
  return c;
}

double cross(const V2& a, const V2& b) { return a.x() * b.y() - a.y() * b.x(); }

// Segments ab and cd come closer than `gap` (or cross).
bool segments_near(const V2& a, const V2& b, const V2& c, const V2& d, double gap) {
  auto side = [](const V2& p, const V2& q, const V2& r) { return cross(q - p, r - p); };
  const bool crossing = side(a, b, c) * side(a, b, d) < 0 && side(c, d, a) * side(c, d, b) < 0;
  if (crossing) return true;
  auto dist = [](const V2& p, const V2& q, const V2& r) {  // point r to segment pq
    const V2 e = q - p;
    const double t = std::clamp((r - p).dot(e) / std::max(e.squaredNorm(), 1e-12), 0.0, 1.0);
    return (p + t * e - r).norm();
  };
  return std::min({dist(a, b, c), dist(a, b, d), dist(c, d, a), dist(c, d, b)}) < gap;
}

// Interior angles of a closed polygon all within [lo, hi] degrees (a flat vertex is no corner).
bool angles_ok(const std::vector<V2>& p, double lo, double hi) {
  const size_t n = p.size();
  for (size_t i = 0; i < n; ++i) {
    const V2 a = p[(i + n - 1) % n] - p[i], b = p[(i + 1) % n] - p[i];
    const double ang = std::acos(std::clamp(a.dot(b) / (a.norm() * b.norm() + 1e-12), -1.0, 1.0)) * 180 / M_PI;
    if (ang < lo || ang > hi) return false;
    if (a.norm() < 6 || b.norm() < 6) return false;
  }
  return true;
}

void fill_poly(Canvas& c, const std::vector<V2>& p, double colour) {
  std::vector<cv::Point> q;
  for (const V2& v : p) q.push_back(fx(v));
  cv::fillPoly(c.img, std::vector<std::vector<cv::Point>>{q}, cv::Scalar(colour), cv::LINE_AA, kShift);
}

// A random simple polygon: n vertices at sorted angles around a centre.
std::vector<V2> random_polygon(Rng& rng, const V2& centre, double radius, int n) {
  for (int attempt = 0; attempt < 50; ++attempt) {
    std::vector<double> ang(static_cast<size_t>(n));
    for (double& a : ang) a = rng.uniform(0, 2 * M_PI);
    std::sort(ang.begin(), ang.end());
    std::vector<V2> p;
    for (double a : ang) {
      const double r = radius * rng.uniform(0.4, 1.0);
      p.push_back(centre + r * V2(std::cos(a), std::sin(a)));
    }
    if (angles_ok(p, 20, 160)) return p;
  }
  return {};
}

void draw_lines(Canvas& c, Rng& rng, std::vector<V2>& pts) {
  const int n = 1 + static_cast<int>(rng.below(5));
  std::vector<std::pair<V2, V2>> segs;
  for (int attempt = 0; attempt < 40 && static_cast<int>(segs.size()) < n; ++attempt) {
    const V2 a = c.random_point(rng), b = c.random_point(rng);
    if ((a - b).norm() < c.min_dim() / 6) continue;
    const double thick = rng.uniform(1, std::max(2.0, 0.02 * c.min_dim()));
    bool clash = false;
    for (const auto& s : segs) clash = clash || segments_near(a, b, s.first, s.second, 2 * thick + 4);
    if (clash) continue;
    segs.push_back({a, b});
    cv::line(c.img, fx(a), fx(b), cv::Scalar(contrasting(rng, c.bg)), static_cast<int>(std::lround(thick)), cv::LINE_AA,
             kShift);
    pts.push_back(a);
    pts.push_back(b);
  }
}

void draw_polygon(Canvas& c, Rng& rng, std::vector<V2>& pts) {
  const double r = rng.uniform(0.2, 0.45) * c.min_dim();
  const V2 centre = c.random_point(rng, 0.25 * c.min_dim());
  const std::vector<V2> p = random_polygon(rng, centre, r, 3 + static_cast<int>(rng.below(3)));
  if (p.empty()) return;
  fill_poly(c, p, contrasting(rng, c.bg));
  pts.insert(pts.end(), p.begin(), p.end());
}

void draw_multiple_polygons(Canvas& c, Rng& rng, std::vector<V2>& pts) {
  std::vector<std::pair<V2, double>> placed;  // bounding circles, kept apart
  const int n = 2 + static_cast<int>(rng.below(4));
  for (int attempt = 0; attempt < 60 && static_cast<int>(placed.size()) < n; ++attempt) {
    const double r = rng.uniform(0.08, 0.2) * c.min_dim();
    const V2 centre = c.random_point(rng, r * 0.5);
    bool clash = false;
    for (const auto& [q, rq] : placed) clash = clash || (q - centre).norm() < r + rq + 4;
    if (clash) continue;
    const std::vector<V2> p = random_polygon(rng, centre, r, 3 + static_cast<int>(rng.below(3)));
    if (p.empty()) continue;
    placed.push_back({centre, r});
    fill_poly(c, p, contrasting(rng, c.bg));
    pts.insert(pts.end(), p.begin(), p.end());
  }
}

void draw_ellipses(Canvas& c, Rng& rng, std::vector<V2>&) {  // no corners: teaches what is not one
  std::vector<std::pair<V2, double>> placed;
  const int n = 1 + static_cast<int>(rng.below(6));
  for (int attempt = 0; attempt < 60 && static_cast<int>(placed.size()) < n; ++attempt) {
    const double ax = rng.uniform(0.05, 0.22) * c.min_dim(), ay = rng.uniform(0.05, 0.22) * c.min_dim();
    const double r = std::max(ax, ay);
    const V2 centre = c.random_point(rng, r * 0.5);
    bool clash = false;
    for (const auto& [q, rq] : placed) clash = clash || (q - centre).norm() < r + rq + 4;
    if (clash) continue;
    placed.push_back({centre, r});
    cv::ellipse(c.img, fx(centre), cv::Size(static_cast<int>(ax * 16), static_cast<int>(ay * 16)), rng.uniform(0, 180), 0,
                360, cv::Scalar(contrasting(rng, c.bg)), cv::FILLED, cv::LINE_AA, kShift);
  }
}

void draw_star(Canvas& c, Rng& rng, std::vector<V2>& pts) {
  const V2 centre = c.random_point(rng, 0.2 * c.min_dim());
  const int n = 3 + static_cast<int>(rng.below(4));
  const double r = rng.uniform(0.2, 0.45) * c.min_dim();
  const double thick = rng.uniform(1.5, std::max(2.5, 0.02 * c.min_dim()));
  const double colour = contrasting(rng, c.bg);
  pts.push_back(centre);
  for (int k = 0; k < n; ++k) {  // tips at spread angles, so no two rays merge
    const double a = 2 * M_PI * (k + rng.uniform(-0.25, 0.25)) / n;
    const V2 tip = centre + r * rng.uniform(0.5, 1.0) * V2(std::cos(a), std::sin(a));
    cv::line(c.img, fx(centre), fx(tip), cv::Scalar(colour), static_cast<int>(std::lround(thick)), cv::LINE_AA, kShift);
    pts.push_back(tip);
  }
}

// A grid of rows x cols cells in a unit square mapped by a random perspective homography.
std::vector<V2> warp_grid(const Eigen::Matrix3d& H, const std::vector<V2>& g) {
  std::vector<V2> o;
  for (const V2& p : g) {
    const Eigen::Vector3d q = H * Eigen::Vector3d(p.x(), p.y(), 1);
    o.push_back(q.head<2>() / q.z());
  }
  return o;
}

Eigen::Matrix3d random_board_homography(const Canvas& c, Rng& rng) {
  // Unit square -> a random convex quadrilateral covering much of the canvas.
  const double W = c.w(), Hh = c.h();
  for (;;) {
    const double cx = rng.uniform(0.35, 0.65) * W, cy = rng.uniform(0.35, 0.65) * Hh;
    const double s = rng.uniform(0.35, 0.7) * std::min(W, Hh), rot = rng.uniform(0, 2 * M_PI);
    std::vector<V2> dst;
    const double corners[4][2] = {{-1, -1}, {1, -1}, {1, 1}, {-1, 1}};
    for (const auto& k : corners) {
      const double x = k[0] * s * rng.uniform(0.7, 1.1), y = k[1] * s * rng.uniform(0.7, 1.1);
      dst.push_back({cx + std::cos(rot) * x - std::sin(rot) * y, cy + std::sin(rot) * x + std::cos(rot) * y});
    }
    if (!angles_ok(dst, 40, 140)) continue;
    cv::Point2f s4[4] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}}, d4[4];
    for (int i = 0; i < 4; ++i) d4[i] = cv::Point2f(static_cast<float>(dst[i].x()), static_cast<float>(dst[i].y()));
    const cv::Mat m = cv::getPerspectiveTransform(s4, d4);
    Eigen::Matrix3d H;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) H(i, j) = m.at<double>(i, j);
    return H;
  }
}

void draw_checkerboard(Canvas& c, Rng& rng, std::vector<V2>& pts) {
  const int rows = 3 + static_cast<int>(rng.below(4)), cols = 3 + static_cast<int>(rng.below(4));
  const Eigen::Matrix3d H = random_board_homography(c, rng);
  std::vector<V2> g;
  for (int i = 0; i <= rows; ++i)
    for (int j = 0; j <= cols; ++j) g.push_back({static_cast<double>(j) / cols, static_cast<double>(i) / rows});
  const std::vector<V2> w = warp_grid(H, g);
  const double a = contrasting(rng, c.bg);
  double b = contrasting(rng, c.bg);
  while (std::abs(a - b) < kMinContrast) b = contrasting(rng, c.bg);
  auto at = [&](int i, int j) { return w[static_cast<size_t>(i * (cols + 1) + j)]; };
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < cols; ++j)
      fill_poly(c, {at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j)}, (i + j) % 2 ? a : b);
  pts.insert(pts.end(), w.begin(), w.end());  // inner X-junctions, border T-junctions, outer corners
}

void draw_stripes(Canvas& c, Rng& rng, std::vector<V2>& pts) {
  const int n = 3 + static_cast<int>(rng.below(6));
  const Eigen::Matrix3d H = random_board_homography(c, rng);
  std::vector<double> cuts = {0, 1};
  for (int k = 1; k < n; ++k) cuts.push_back(rng.uniform(0.05, 0.95));
  std::sort(cuts.begin(), cuts.end());
  std::vector<double> keep = {cuts[0]};  // stripes at least 6 % wide
  for (size_t k = 1; k < cuts.size(); ++k)
    if (cuts[k] - keep.back() >= 0.06) keep.push_back(cuts[k]);
  keep.back() = 1;
  double prev = -1;
  for (size_t k = 0; k + 1 < keep.size(); ++k) {
    double col = contrasting(rng, c.bg);
    while (std::abs(col - prev) < kMinContrast) col = contrasting(rng, c.bg);
    prev = col;
    const std::vector<V2> q = warp_grid(H, {{keep[k], 0}, {keep[k + 1], 0}, {keep[k + 1], 1}, {keep[k], 1}});
    fill_poly(c, q, col);
  }
  for (double x : keep) {
    const std::vector<V2> e = warp_grid(H, {{x, 0}, {x, 1}});
    pts.insert(pts.end(), e.begin(), e.end());
  }
}

void draw_cube(Canvas& c, Rng& rng, std::vector<V2>& pts) {
  const double s = rng.uniform(0.15, 0.3) * c.min_dim();
  Eigen::Matrix3d R = (Eigen::AngleAxisd(rng.uniform(0, 2 * M_PI), Eigen::Vector3d::UnitZ()) *
                       Eigen::AngleAxisd(rng.uniform(0.3, 1.2) * (rng.uniform() < 0.5 ? 1 : -1), Eigen::Vector3d::UnitX()) *
                       Eigen::AngleAxisd(rng.uniform(0.3, 1.2) * (rng.uniform() < 0.5 ? 1 : -1), Eigen::Vector3d::UnitY()))
                          .toRotationMatrix();
  const V2 centre = c.random_point(rng, 0.3 * c.min_dim());
  std::vector<Eigen::Vector3d> v;
  for (int k = 0; k < 8; ++k) v.push_back(R * Eigen::Vector3d(k & 1 ? s : -s, k & 2 ? s : -s, k & 4 ? s : -s));
  const int faces[6][4] = {{0, 1, 3, 2}, {4, 6, 7, 5}, {0, 4, 5, 1}, {2, 3, 7, 6}, {0, 2, 6, 4}, {1, 5, 7, 3}};
  std::vector<bool> used(8, false);
  for (const auto& f : faces) {  // orthographic view along +z: a face is seen when its normal points at -z
    Eigen::Vector3d n = (v[f[1]] - v[f[0]]).cross(v[f[3]] - v[f[0]]);
    if (n.dot(v[f[0]] + v[f[2]]) < 0) n = -n;  // outward (the cube is centred at the origin)
    if (n.z() > -1e-3 * n.norm()) continue;
    std::vector<V2> q;
    for (int k : f) q.push_back(centre + v[static_cast<size_t>(k)].head<2>()), used[static_cast<size_t>(k)] = true;
    fill_poly(c, q, contrasting(rng, c.bg));
  }
  for (int k = 0; k < 8; ++k)
    if (used[static_cast<size_t>(k)]) pts.push_back(centre + v[static_cast<size_t>(k)].head<2>());
}

}  // namespace

const char* shape_kind_name(ShapeKind k) {
  static const char* n[] = {"lines", "polygon", "multiple_polygons", "ellipses", "star",
                            "checkerboard", "stripes", "cube", "noise"};
  return n[static_cast<int>(k)];
}

void ShapesOptions::check() const {
  if (height < 16 || width < 16 || height % 8 || width % 8)
    fail("shapes", "image size ", width, "x", height, " must be multiples of 8, at least 16");
  if (blur_sigma_max < 0 || noise_sigma_max < 0) fail("shapes", "blur and noise sigmas must be >= 0");
}

uint64_t epoch_shuffled(uint64_t seed, uint64_t index, uint64_t n) {
  if (n == 0) fail("epoch_shuffled", "no items to draw from");
  std::vector<uint64_t> perm(n);
  std::iota(perm.begin(), perm.end(), 0);
  Rng prng(sample_seed(seed, index / n));
  for (uint64_t i = n - 1; i > 0; --i) std::swap(perm[i], perm[prng.below(i + 1)]);
  return perm[index % n];
}

uint64_t sample_seed(uint64_t seed, uint64_t index) {
  uint64_t z = seed * 0x9E3779B97F4A7C15ULL + index + 0x632BE59BD9B4E019ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

ShapesSample draw_shapes(const ShapesOptions& o, uint64_t seed, uint64_t index) {
  Rng rng(sample_seed(seed, index));
  const ShapeKind kind = o.kinds.empty() ? static_cast<ShapeKind>(rng.below(kShapeKinds))
                                         : o.kinds[static_cast<size_t>(rng.below(o.kinds.size()))];
  return draw_shapes(o, kind, rng);
}

ShapesSample draw_shapes(const ShapesOptions& o, ShapeKind kind, Rng& rng) {
  o.check();
  Canvas c = background(o.width * kScale, o.height * kScale, rng);
  std::vector<V2> p;
  switch (kind) {
    case ShapeKind::kLines: draw_lines(c, rng, p); break;
    case ShapeKind::kPolygon: draw_polygon(c, rng, p); break;
    case ShapeKind::kMultiplePolygons: draw_multiple_polygons(c, rng, p); break;
    case ShapeKind::kEllipses: draw_ellipses(c, rng, p); break;
    case ShapeKind::kStar: draw_star(c, rng, p); break;
    case ShapeKind::kCheckerboard: draw_checkerboard(c, rng, p); break;
    case ShapeKind::kStripes: draw_stripes(c, rng, p); break;
    case ShapeKind::kCube: draw_cube(c, rng, p); break;
    case ShapeKind::kNoise: break;
  }
  cv::Mat small;
  cv::resize(c.img, small, cv::Size(o.width, o.height), 0, 0, cv::INTER_AREA);
  const double blur = rng.uniform(0, o.blur_sigma_max);
  if (blur > 0.2) cv::GaussianBlur(small, small, cv::Size(0, 0), blur);
  const double noise = rng.uniform(0, o.noise_sigma_max);
  ShapesSample s;
  s.kind = kind;
  s.image = cv::Mat(o.height, o.width, CV_8UC1);
  for (int y = 0; y < o.height; ++y)
    for (int x = 0; x < o.width; ++x) {
      const double v = small.at<float>(y, x) + noise * rng.normal();
      s.image.at<uint8_t>(y, x) = static_cast<uint8_t>(std::clamp(std::lround(v), 0L, 255L));
    }
  for (const V2& q : p) {  // canvas pixel centre i maps to (i + 0.5) / scale - 0.5
    const V2 r = (q + V2(0.5, 0.5)) / kScale - V2(0.5, 0.5);
    if (r.x() >= 0 && r.y() >= 0 && r.x() <= o.width - 1 && r.y() <= o.height - 1) s.points.push_back(r);
  }
  return s;
}

cv::Mat shapes_preview(const ShapesOptions& o, uint64_t seed, int per_kind) {
  const int S = 2;  // drawn at 2x so the labels can be seen
  cv::Mat sheet(kShapeKinds * o.height * S, per_kind * o.width * S, CV_8UC3, cv::Scalar(0, 0, 0));
  for (int k = 0; k < kShapeKinds; ++k)
    for (int i = 0; i < per_kind; ++i) {
      Rng rng(sample_seed(seed, static_cast<uint64_t>(k * per_kind + i)));
      const ShapesSample s = draw_shapes(o, static_cast<ShapeKind>(k), rng);
      cv::Mat big, col;
      cv::resize(s.image, big, cv::Size(), S, S, cv::INTER_NEAREST);
      cv::cvtColor(big, col, cv::COLOR_GRAY2BGR);
      for (const V2& p : s.points)
        cv::circle(col, cv::Point(static_cast<int>(std::lround((p.x() + 0.5) * S - 0.5)),
                                  static_cast<int>(std::lround((p.y() + 0.5) * S - 0.5))),
                   2, cv::Scalar(0, 0, 255), cv::FILLED);
      if (i == 0)
        cv::putText(col, shape_kind_name(s.kind), cv::Point(3, 12), cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(0, 255, 255));
      col.copyTo(sheet(cv::Rect(i * o.width * S, k * o.height * S, o.width * S, o.height * S)));
    }
  return sheet;
}

}  // namespace evn::train
