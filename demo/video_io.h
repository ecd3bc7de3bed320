// Reading any video OpenCV reads, and writing y4m (lossless, our own writer)
// or avi/mp4 (OpenCV's writer). Outputs go to a temporary name and are renamed
// into place on Close(), so a failed run leaves no half-written file.
#ifndef KNOTCAST_DEMO_VIDEO_IO_H_
#define KNOTCAST_DEMO_VIDEO_IO_H_

#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>

#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>

#include "knotcast/image.h"
#include "knotcast/status.h"

namespace knotcast::demo {

class VideoSource {
 public:
  // Fails with a one-line reason when the file is missing, unreadable or empty.
  static Result<std::unique_ptr<VideoSource>> Open(const std::string& path);
  // The first frame is read by Open(); false at the end.
  bool Read(cv::Mat* frame);
  int width() const { return first_.cols; }
  int height() const { return first_.rows; }
  uint32_t fps_num() const { return fps_num_; }
  uint32_t fps_den() const { return fps_den_; }
  // Frames the file says it holds (an estimate for some containers); 0 when unknown.
  uint32_t expected_frames() const { return expected_frames_; }
  // What the reader leaves out without failing (a y4m's last frame cut short); empty when nothing.
  const std::string& warning() const { return warning_; }

 private:
  cv::VideoCapture cap_;
  cv::Mat first_;
  bool first_pending_ = true;
  uint32_t fps_num_ = 30, fps_den_ = 1;
  uint32_t expected_frames_ = 0;
  std::string warning_;
};

class VideoSink {
 public:
  // y4m, avi (FFV1, lossless) or mp4 (MPEG-4 part 2), chosen by the extension.
  static Result<std::unique_ptr<VideoSink>> Create(const std::string& path, int width, int height, uint32_t fps_num,
                                                   uint32_t fps_den);
  ~VideoSink();
  Status Write(const cv::Mat& bgr);
  Status Close();  // renames the finished file into place

 private:
  std::string path_, tmp_;
  int width_ = 0, height_ = 0;
  std::FILE* y4m_ = nullptr;
  cv::VideoWriter writer_;
  cv::Mat yuv_, padded_;
  size_t frames_ = 0;  // written
  bool closed_ = false;
};

// The frame rate as a fraction, e.g. 23.976 -> 24000/1001.
void RationalFps(double fps, uint32_t* num, uint32_t* den);

// Where an output is written before it is whole: ".part-NAME" beside it
// (the extension kept, which OpenCV's writers need).
std::string PartialPath(const std::string& path);
// Renames the finished `partial` to `path`; on failure removes it.
Status MoveIntoPlace(const std::string& partial, const std::string& path);

// Temporaries a signal must not leave behind, such as a VideoSink's:
// RemoveTemporaries() unlinks those added and not yet forgotten, and is
// async-signal-safe (for a SIGINT or SIGTERM handler).
void AddTemporary(const std::string& path);
void ForgetTemporary(const std::string& path);
void RemoveTemporaries();

// The picture as an OpenCV matrix over the same bytes (no copy), and an
// 8-bit BGR matrix copied into a picture.
inline cv::Mat AsMat(const Image& im) { return cv::Mat(im.height, im.width, CV_8UC3, const_cast<uint8_t*>(im.pixels.data())); }
inline Image FromMat(const cv::Mat& bgr) {
  Image im(bgr.cols, bgr.rows);
  bgr.copyTo(AsMat(im));
  return im;
}

// Writes a picture (PNG, JPEG, ... by the extension) through PartialPath,
// so that a failure leaves nothing behind.
Status WritePicture(const std::string& path, const cv::Mat& picture);

// What CopyToY4m wrote.
struct ClipInfo {
  int width = 0, height = 0;
  size_t frames = 0;
  uint32_t fps_num = 30, fps_den = 1;
  double duration_s() const { return frames * double(fps_den) / fps_num; }
};
// Copies `input` (any video OpenCV reads) to the y4m file `output`, frames
// as knotcast reads them: the first `max_frames` (0: all), cropped to even
// sizes when `even` (what 4:2:0 encoders take).
Result<ClipInfo> CopyToY4m(const std::string& input, const std::string& output, size_t max_frames, bool even);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_VIDEO_IO_H_
