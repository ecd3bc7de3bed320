#include "synthetic_clip.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>

#include "video_io.h"

namespace knotcast::demo {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Bilinear sample of a CV_32F plane; coordinates are clamped to the plane.
double Sample(const cv::Mat& plane, double x, double y) {
  x = std::clamp(x, 0.0, plane.cols - 1.0);
  y = std::clamp(y, 0.0, plane.rows - 1.0);
  const int x0 = std::min(static_cast<int>(x), plane.cols - 2);
  const int y0 = std::min(static_cast<int>(y), plane.rows - 2);
  const double fx = x - x0, fy = y - y0;
  const float* r0 = plane.ptr<float>(y0);
  const float* r1 = plane.ptr<float>(y0 + 1);
  return (1 - fy) * ((1 - fx) * r0[x0] + fx * r0[x0 + 1]) + fy * ((1 - fx) * r1[x0] + fx * r1[x0 + 1]);
}

// Zero-mean noise blurred at each scale, each octave normalised to unit
// deviation, weighted so coarse structure dominates but fine detail remains.
cv::Mat Octaves(cv::RNG& rng, cv::Size size, const std::vector<std::pair<double, double>>& sigma_weight) {
  cv::Mat sum = cv::Mat::zeros(size, CV_32F);
  for (const auto& [sigma, weight] : sigma_weight) {
    cv::Mat n(size, CV_32F);
    rng.fill(n, cv::RNG::NORMAL, 0.0, 1.0);
    cv::GaussianBlur(n, n, cv::Size(), sigma, sigma, cv::BORDER_REFLECT);
    cv::Scalar mean, dev;
    cv::meanStdDev(n, mean, dev);
    sum += (n - mean[0]) * (weight / std::max(dev[0], 1e-9));
  }
  cv::Scalar mean, dev;
  cv::meanStdDev(sum, mean, dev);
  return (sum - mean[0]) / std::max(dev[0], 1e-9);
}

}  // namespace

SyntheticClip::SyntheticClip(const ClipConfig& config) : config_(config) {
  const double reach = std::abs(config_.shift_x) + std::abs(config_.shift_y) + std::abs(config_.bump_amplitude) +
                       std::abs(config_.rotation_deg) * kPi / 180 * std::hypot(config_.width, config_.height) / 2;
  margin_ = static_cast<int>(std::ceil(reach)) + 16;
  const cv::Size size(config_.width + 2 * margin_, config_.height + 2 * margin_);
  cv::RNG rng(config_.seed * 0x9E3779B97F4A7C15ull + 12345);
  const cv::Mat luma = Octaves(rng, size, {{1.2, 0.6}, {2.5, 0.8}, {5, 1.0}, {10, 1.0}, {20, 0.8}});
  const cv::Mat chroma_a = Octaves(rng, size, {{4, 0.7}, {12, 1.0}});
  const cv::Mat chroma_b = Octaves(rng, size, {{4, 0.7}, {12, 1.0}});
  const double c = config_.contrast;
  texture_.resize(3);
  // Keep clear of 0 and 255 so the noise is not clipped much.
  auto plane = [&](const cv::Mat& m) {
    cv::Mat out = m.clone();
    cv::max(out, 12.0, out);
    cv::min(out, 243.0, out);
    return out;
  };
  texture_[0] = plane(luma * c + chroma_a * (0.35 * c) + 120.0);  // B
  texture_[1] = plane(luma * c + 128.0);                          // G
  texture_[2] = plane(luma * c + chroma_b * (0.35 * c) + 136.0);  // R
}

SyntheticClip::Pose SyntheticClip::PoseAt(int t) const {
  Pose p;
  const double w = config_.width, h = config_.height;
  p.tx = config_.shift_x * std::sin(2 * kPi * t / 80.0);
  p.ty = config_.shift_y * (std::sin(2 * kPi * t / 50.0 + 0.5) - std::sin(0.5));
  const double a = config_.rotation_deg * kPi / 180 * std::sin(2 * kPi * t / 70.0);
  p.cos_a = std::cos(a);
  p.sin_a = std::sin(a);
  p.centre = cv::Point2d((w - 1) / 2.0, (h - 1) / 2.0);
  // The bump's centre wanders about the middle of the frame; its
  // displacement grows from zero and turns.
  p.bump_centre = cv::Point2d(w * (0.5 + 0.15 * std::sin(2 * kPi * t / 60.0)), h * (0.45 + 0.12 * std::cos(2 * kPi * t / 45.0)));
  p.bump_amp = cv::Point2d(config_.bump_amplitude * std::sin(2 * kPi * t / 40.0),
                           0.7 * config_.bump_amplitude * std::sin(2 * kPi * t / 55.0));
  return p;
}

cv::Point2d SyntheticClip::Bump(const Pose& pose, cv::Point2d p) const {
  const cv::Point2d d = p - pose.bump_centre;
  const double g = std::exp(-(d.x * d.x + d.y * d.y) / (2 * config_.bump_radius * config_.bump_radius));
  return pose.bump_amp * g;
}

cv::Point2d SyntheticClip::Forward(const Pose& pose, cv::Point2d p) const {
  const cv::Point2d d = p + Bump(pose, p) - pose.centre;
  return cv::Point2d(pose.cos_a * d.x - pose.sin_a * d.y + pose.centre.x + pose.tx,
                     pose.sin_a * d.x + pose.cos_a * d.y + pose.centre.y + pose.ty);
}

cv::Point2d SyntheticClip::Inverse(const Pose& pose, cv::Point2d q) const {
  const cv::Point2d d = q - pose.centre - cv::Point2d(pose.tx, pose.ty);
  const cv::Point2d r(pose.cos_a * d.x + pose.sin_a * d.y + pose.centre.x, -pose.sin_a * d.x + pose.cos_a * d.y + pose.centre.y);
  // Solve p + Bump(p) = r. The bump's Jacobian is small (amplitude / radius
  // times e^-1/2, about 0.06), so the fixed-point iteration is a strong
  // contraction: 12 steps reach machine precision.
  cv::Point2d p = r;
  for (int i = 0; i < 12; ++i) p = r - Bump(pose, p);
  return p;
}

cv::Point2d SyntheticClip::Forward(int t, cv::Point2d p) const { return Forward(PoseAt(t), p); }
cv::Point2d SyntheticClip::Inverse(int t, cv::Point2d q) const { return Inverse(PoseAt(t), q); }

cv::Mat SyntheticClip::Frame(int t, bool noise) const {
  const int w = config_.width, h = config_.height;
  cv::Mat out(h, w, CV_8UC3);
  cv::Mat n;
  if (noise && config_.noise_sigma > 0) {
    cv::RNG rng(config_.seed * 1000003ull + static_cast<uint64_t>(t) * 7919 + 1);
    n.create(h, w, CV_32FC3);
    rng.fill(n, cv::RNG::NORMAL, 0.0, config_.noise_sigma);
  }
  const Pose pose = PoseAt(t);
  for (int y = 0; y < h; ++y) {
    uint8_t* row = out.ptr<uint8_t>(y);
    for (int x = 0; x < w; ++x) {
      const cv::Point2d p = Inverse(pose, cv::Point2d(x, y));
      for (int ch = 0; ch < 3; ++ch) {
        double v = Sample(texture_[ch], p.x + margin_, p.y + margin_);
        if (!n.empty()) v += n.ptr<float>(y)[3 * x + ch];
        row[3 * x + ch] = cv::saturate_cast<uint8_t>(v);
      }
    }
  }
  return out;
}

Image SyntheticClip::FrameImage(int t, bool noise) const {
  const cv::Mat m = Frame(t, noise);
  Image img(m.cols, m.rows);
  for (int y = 0; y < m.rows; ++y) std::copy(m.ptr<uint8_t>(y), m.ptr<uint8_t>(y) + 3 * m.cols, img.row(y));
  return img;
}

Status SyntheticClip::WriteVideo(const std::string& path, int frames) const {
  if (frames < 0) frames = config_.frames;
  auto sink = demo::VideoSink::Create(path, config_.width, config_.height, config_.fps_num, config_.fps_den);
  if (!sink.ok()) return sink.status();
  for (int t = 0; t < frames; ++t) KNOTCAST_RETURN_IF_ERROR(sink.value()->Write(Frame(t)));
  return sink.value()->Close();
}

FrameView ViewOf(const cv::Mat& bgr) {
  return FrameView{bgr.data, bgr.cols, bgr.rows, static_cast<std::ptrdiff_t>(bgr.step[0])};
}

cv::Mat MatOf(const Image& image) {
  return cv::Mat(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.pixels.data())).clone();
}

GroundTruthKnots::GroundTruthKnots(const SyntheticClip* clip, int columns, int rows)
    : clip_(clip), columns_(columns), rows_(rows) {}

KnotSet GroundTruthKnots::Report() const {
  KnotSet s;
  for (const cv::Point2d& p : origins_) {
    const cv::Point2d q = clip_->Forward(frame_, p);
    s.knots.push_back(Knot{static_cast<float>(q.x), static_cast<float>(q.y)});
  }
  s.repaired.assign(s.knots.size(), 0);
  s.generation = generation_;
  return s;
}

Result<KnotSet> GroundTruthKnots::Track(const FrameView& frame) {
  if (frame.width != clip_->width() || frame.height != clip_->height()) return InvalidArgument("wrong frame size");
  ++frame_;
  if (origins_.empty()) return Reseed(frame);
  return Report();
}

Result<KnotSet> GroundTruthKnots::Reseed(const FrameView& frame) {
  if (frame.width != clip_->width() || frame.height != clip_->height()) return InvalidArgument("wrong frame size");
  // A jittered grid in the current frame, clear of the border knots.
  origins_.clear();
  const double w = clip_->width(), h = clip_->height();
  for (int j = 0; j < rows_; ++j) {
    for (int i = 0; i < columns_; ++i) {
      const double x = w * (i + 0.5 + 0.2 * std::sin(3.1 * i + 1.7 * j)) / columns_;
      const double y = h * (j + 0.5 + 0.2 * std::cos(2.3 * i + 0.9 * j)) / rows_;
      origins_.push_back(clip_->Inverse(frame_, cv::Point2d(x, y)));
    }
  }
  ++generation_;
  return Report();
}

double MeanAbsDiff(const Image& a, const Image& b) {
  double sum = 0;
  for (size_t i = 0; i < a.pixels.size(); ++i) sum += std::abs(int(a.pixels[i]) - int(b.pixels[i]));
  return sum / double(a.pixels.size());
}

double Ssim(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat ga, gb;
  cv::cvtColor(a, ga, cv::COLOR_BGR2GRAY);
  cv::cvtColor(b, gb, cv::COLOR_BGR2GRAY);
  ga.convertTo(ga, CV_64F);
  gb.convertTo(gb, CV_64F);
  const double c1 = (0.01 * 255) * (0.01 * 255), c2 = (0.03 * 255) * (0.03 * 255);
  auto blur = [](const cv::Mat& m) {
    cv::Mat o;
    cv::GaussianBlur(m, o, cv::Size(11, 11), 1.5, 1.5, cv::BORDER_REFLECT);
    return o;
  };
  const cv::Mat ma = blur(ga), mb = blur(gb);
  const cv::Mat saa = blur(ga.mul(ga)) - ma.mul(ma);
  const cv::Mat sbb = blur(gb.mul(gb)) - mb.mul(mb);
  const cv::Mat sab = blur(ga.mul(gb)) - ma.mul(mb);
  cv::Mat num = (2 * ma.mul(mb) + c1).mul(2 * sab + c2);
  cv::Mat den = (ma.mul(ma) + mb.mul(mb) + c1).mul(saa + sbb + c2);
  cv::Mat map;
  cv::divide(num, den, map);
  return cv::mean(map)[0];
}

double Psnr(const cv::Mat& a, const cv::Mat& b) { return cv::PSNR(a, b); }

}  // namespace knotcast::demo
