// A synthetic video clip with known motion, for measuring the tracker and the
// codec against ground truth.
//
// Frame 0 is a smooth random colour texture with detail at several scales (a
// sum of blurred noise octaves). Frame t shows that texture moved by a known
// smooth deformation F_t: a global translation and a small rotation about the
// frame centre, after a smooth local bump that wanders over the picture (like
// a face turning slightly in a still scene). Each frame has its own Gaussian
// sensor noise. Everything is deterministic in the seed.
//
// Frames are rendered by backward mapping: pixel q of frame t shows the
// texture at F_t^-1(q), sampled bilinearly from the noise-free texture, so
// Forward() is exactly where a point of frame 0 is in frame t.
#ifndef KNOTCAST_DEMO_SYNTHETIC_CLIP_H_
#define KNOTCAST_DEMO_SYNTHETIC_CLIP_H_

#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "knotcast/encoder.h"
#include "knotcast/image.h"
#include "knotcast/status.h"

namespace knotcast::demo {

struct ClipConfig {
  int width = 240;             // pixels
  int height = 176;
  int frames = 61;             // frames 0..frames-1
  uint32_t fps_num = 30;       // frame rate written into y4m files
  uint32_t fps_den = 1;
  uint64_t seed = 1;           // texture and noise
  double noise_sigma = 2.0;    // sensor noise, grey levels
  double contrast = 45.0;      // standard deviation of the texture's luma, grey levels
  // Motion. Every term is zero at t = 0, so frame 0 is the undeformed texture.
  double shift_x = 6.0;        // translation amplitude, pixels
  double shift_y = 3.0;
  double rotation_deg = 2.0;   // rotation amplitude about the frame centre
  double bump_amplitude = 3.0; // displacement at the bump's centre, pixels
  double bump_radius = 30.0;   // Gaussian radius of the bump, pixels
};

class SyntheticClip {
 public:
  explicit SyntheticClip(const ClipConfig& config = {});

  const ClipConfig& config() const { return config_; }
  int width() const { return config_.width; }
  int height() const { return config_.height; }
  int frames() const { return config_.frames; }

  // Where the point p of frame 0 is in frame t (pixel centres at integers).
  cv::Point2d Forward(int t, cv::Point2d p) const;
  // The point of frame 0 that frame t shows at q: Forward(t, Inverse(t, q)) == q.
  cv::Point2d Inverse(int t, cv::Point2d q) const;

  // Frame t, 8-bit BGR, sensor noise included (or not).
  cv::Mat Frame(int t, bool noise = true) const;
  Image FrameImage(int t, bool noise = true) const;

  // Writes frames [0, frames) as a y4m file (knotcast::demo::VideoSink).
  Status WriteVideo(const std::string& path, int frames = -1) const;

 private:
  // The deformation's parameters at one time.
  struct Pose {
    double tx, ty, cos_a, sin_a;  // translation, rotation about `centre`
    cv::Point2d centre;           // frame centre
    cv::Point2d bump_centre;      // frame-0 coordinates
    cv::Point2d bump_amp;         // displacement at the bump's centre
  };
  Pose PoseAt(int t) const;
  cv::Point2d Bump(const Pose& pose, cv::Point2d p) const;
  cv::Point2d Forward(const Pose& pose, cv::Point2d p) const;
  cv::Point2d Inverse(const Pose& pose, cv::Point2d q) const;

  ClipConfig config_;
  int margin_;                   // texture pixels beyond the frame on each side
  std::vector<cv::Mat> texture_; // B, G, R planes, CV_32F, (h + 2 margin) x (w + 2 margin)
};

// Views a cv::Mat (8-bit BGR) as the codec's FrameView.
FrameView ViewOf(const cv::Mat& bgr);
cv::Mat MatOf(const Image& image);  // a copy

// A knot source that reports the true positions from the clip: a real
// alternative to the tracker, not a model of it. It follows the encoder's
// calling pattern: Reseed() on frame 0, then Track() once per frame (which
// advances to the next frame), with Reseed() on the same frame when the
// encoder makes a keyframe.
class GroundTruthKnots : public KnotSource {
 public:
  GroundTruthKnots(const SyntheticClip* clip, int columns = 8, int rows = 6);
  Result<KnotSet> Track(const FrameView& frame) override;
  Result<KnotSet> Reseed(const FrameView& frame) override;
  int frame() const { return frame_; }

 private:
  KnotSet Report() const;
  const SyntheticClip* clip_;
  int columns_, rows_;
  int frame_ = 0;
  uint32_t generation_ = 0;
  std::vector<cv::Point2d> origins_;  // the knots' positions in frame 0
};

// Mean luma SSIM (Gaussian 11x11, sigma 1.5, the usual constants) and PSNR
// over all channels of two 8-bit BGR pictures.
double Ssim(const cv::Mat& a, const cv::Mat& b);
double Psnr(const cv::Mat& a, const cv::Mat& b);
// Mean absolute difference of two pictures of one size, over all channels.
double MeanAbsDiff(const Image& a, const Image& b);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_SYNTHETIC_CLIP_H_
