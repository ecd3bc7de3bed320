#include "video_io.h"

#include <unistd.h>

#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <mutex>
#include <sstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace knotcast::demo {
namespace {

std::string Extension(const std::string& path) {
  const size_t dot = path.find_last_of('.');
  if (dot == std::string::npos || path.find('/', dot) != std::string::npos) return "";
  std::string e = path.substr(dot + 1);
  for (char& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

// A note when the y4m file at `path` ends in a frame cut short, which
// FFmpeg's reader drops without a word; empty when it does not, or when the
// file is not one this can follow (an unknown colour space, frame headers
// out of step).
std::string Y4mCutShort(const std::string& path) {
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  const std::streamoff size = f.tellg();
  f.seekg(0);
  std::string line;
  if (!f || !std::getline(f, line) || line.rfind("YUV4MPEG2 ", 0) != 0) return "";
  size_t w = 0, h = 0;
  std::string c = "420";
  std::istringstream tags(line.substr(10));
  for (std::string t; tags >> t;) {
    if (t[0] == 'W') w = std::strtoul(t.c_str() + 1, nullptr, 10);
    if (t[0] == 'H') h = std::strtoul(t.c_str() + 1, nullptr, 10);
    if (t[0] == 'C') c = t.substr(1);
  }
  const size_t luma = w * h, cw = (w + 1) / 2, ch = (h + 1) / 2;
  size_t frame = 0;
  if (c.rfind("420", 0) == 0) frame = luma + 2 * cw * ch;
  else if (c.rfind("422", 0) == 0) frame = luma + 2 * cw * h;
  else if (c.rfind("444alpha", 0) == 0) frame = 4 * luma;
  else if (c.rfind("444", 0) == 0) frame = 3 * luma;
  else if (c.rfind("mono", 0) == 0) frame = luma;
  const size_t p = c.find('p');
  if ((p != std::string::npos && p + 1 < c.size() && std::isdigit(static_cast<unsigned char>(c[p + 1]))) ||
      (c.rfind("mono", 0) == 0 && c.size() > 4))
    frame *= 2;  // 9 to 16 bits a sample
  if (frame == 0) return "";
  const uint64_t end = uint64_t(size);
  auto cut = [&](uint64_t have) {
    return path + " ends in a frame cut short (" + std::to_string(have) + " of its " + std::to_string(frame) +
           " bytes), left out";
  };
  uint64_t pos = line.size() + 1;
  while (pos < end) {
    f.seekg(std::streamoff(pos));
    if (!std::getline(f, line) || f.eof()) return cut(0);  // within the frame's header
    if (line.rfind("FRAME", 0) != 0) return "";
    const uint64_t data = pos + line.size() + 1;
    if (data + frame > end) return cut(end - data);
    pos = data + frame;
  }
  return "";
}

// Fixed slots, so that a signal handler reads them without locks or
// allocation; `used` is set after the path is written and cleared before
// it is reused.
struct TemporarySlot {
  std::atomic<bool> used{false};
  char path[4096];
};
TemporarySlot g_temporaries[16];
std::mutex g_temporaries_mu;

}  // namespace

void AddTemporary(const std::string& path) {
  std::lock_guard<std::mutex> lock(g_temporaries_mu);
  if (path.size() >= sizeof(TemporarySlot::path)) return;
  for (TemporarySlot& t : g_temporaries)
    if (!t.used.load()) {
      std::memcpy(t.path, path.c_str(), path.size() + 1);
      t.used.store(true);
      return;
    }
}

void ForgetTemporary(const std::string& path) {
  std::lock_guard<std::mutex> lock(g_temporaries_mu);
  for (TemporarySlot& t : g_temporaries)
    if (t.used.load() && path == t.path) {
      t.used.store(false);
      return;
    }
}

void RemoveTemporaries() {
  for (TemporarySlot& t : g_temporaries)
    if (t.used.load()) unlink(t.path);
}

std::string PartialPath(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  const std::string dir = slash == std::string::npos ? "" : path.substr(0, slash + 1);
  const std::string name = slash == std::string::npos ? path : path.substr(slash + 1);
  return dir + ".part-" + name;
}

Status MoveIntoPlace(const std::string& partial, const std::string& path) {
  if (std::rename(partial.c_str(), path.c_str()) == 0) return Status::Ok();
  std::remove(partial.c_str());
  return IoError("cannot write " + path);
}

Result<ClipInfo> CopyToY4m(const std::string& input, const std::string& output, size_t max_frames, bool even) {
  auto in = VideoSource::Open(input);
  if (!in.ok()) return in.status();
  ClipInfo info;
  info.width = in.value()->width(), info.height = in.value()->height();
  if (even) info.width &= ~1, info.height &= ~1;
  if (info.width < 16 || info.height < 16) return InvalidArgument(input + ": too small a picture");
  info.fps_num = in.value()->fps_num(), info.fps_den = in.value()->fps_den();
  auto out = VideoSink::Create(output, info.width, info.height, info.fps_num, info.fps_den);
  if (!out.ok()) return out.status();
  cv::Mat f;
  while ((max_frames == 0 || info.frames < max_frames) && in.value()->Read(&f)) {
    KNOTCAST_RETURN_IF_ERROR(out.value()->Write(f(cv::Rect(0, 0, info.width, info.height))));
    ++info.frames;
  }
  KNOTCAST_RETURN_IF_ERROR(out.value()->Close());
  return info;
}

void RationalFps(double fps, uint32_t* num, uint32_t* den) {
  *num = 30;
  *den = 1;
  if (!(fps > 0.1 && fps < 1000)) return;
  double best = 1e9;
  for (uint32_t d : {1u, 1001u, 125u, 2u, 4u, 100u, 1000u}) {
    const double n = std::round(fps * d);
    const double e = std::abs(n / d - fps);
    if (e < best - 1e-9) {
      best = e;
      *num = static_cast<uint32_t>(n);
      *den = d;
    }
    if (e < 1e-6) break;
  }
}

Result<std::unique_ptr<VideoSource>> VideoSource::Open(const std::string& path) {
  if (!std::ifstream(path).good()) return IoError("cannot open " + path + ": no such file or not readable");
  std::unique_ptr<VideoSource> s(new VideoSource());
  try {
    if (!s->cap_.open(path, cv::CAP_FFMPEG)) return IoError("cannot read video " + path);
    if (!s->cap_.read(s->first_) || s->first_.empty()) return IoError("no frames in video " + path);
  } catch (const cv::Exception&) {
    return IoError("cannot read video " + path);
  }
  if (s->first_.type() != CV_8UC3) return Unsupported("video " + path + " is not 8-bit colour");
  if (Extension(path) == "y4m") s->warning_ = Y4mCutShort(path);
  RationalFps(s->cap_.get(cv::CAP_PROP_FPS), &s->fps_num_, &s->fps_den_);
  const double count = s->cap_.get(cv::CAP_PROP_FRAME_COUNT);
  s->expected_frames_ = std::isfinite(count) && count >= 1 && count < 1e9 ? static_cast<uint32_t>(count) : 0;
  return s;
}

bool VideoSource::Read(cv::Mat* frame) {
  if (first_pending_) {
    first_pending_ = false;
    *frame = first_;
    return true;
  }
  try {
    if (!cap_.read(*frame) || frame->empty()) return false;
  } catch (const cv::Exception&) {
    return false;
  }
  return frame->cols == first_.cols && frame->rows == first_.rows && frame->type() == CV_8UC3;
}

Result<std::unique_ptr<VideoSink>> VideoSink::Create(const std::string& path, int width, int height, uint32_t fps_num,
                                                     uint32_t fps_den) {
  std::unique_ptr<VideoSink> s(new VideoSink());
  s->path_ = path;
  s->tmp_ = PartialPath(path);
  s->width_ = width;
  s->height_ = height;
  const std::string ext = Extension(path);
  if (ext == "y4m") {
    AddTemporary(s->tmp_);
    s->y4m_ = std::fopen(s->tmp_.c_str(), "wb");
    if (!s->y4m_) return IoError("cannot write " + path);
    std::fprintf(s->y4m_, "YUV4MPEG2 W%d H%d F%u:%u Ip A1:1 C420jpeg\n", width, height, fps_num, fps_den);
  } else if (ext == "avi" || ext == "mp4") {
    // OpenCV's writer rounds odd sizes down; only y4m keeps them.
    if ((width | height) & 1)
      return InvalidArgument("output " + path + ": a " + std::to_string(width) + "x" + std::to_string(height) +
                             " picture needs .y4m output (avi and mp4 need even sizes)");
    const int fourcc = ext == "avi" ? cv::VideoWriter::fourcc('F', 'F', 'V', '1') : cv::VideoWriter::fourcc('m', 'p', '4', 'v');
    AddTemporary(s->tmp_);
    try {
      s->writer_.open(s->tmp_, cv::CAP_FFMPEG, fourcc, double(fps_num) / fps_den, cv::Size(width, height));
    } catch (const cv::Exception&) {
    }
    if (!s->writer_.isOpened()) return IoError("cannot write " + path);
  } else {
    return InvalidArgument("output " + path + " must end in .y4m, .avi or .mp4");
  }
  return s;
}

VideoSink::~VideoSink() {
  if (closed_) return;
  if (y4m_) std::fclose(y4m_);
  if (writer_.isOpened()) writer_.release();
  std::remove(tmp_.c_str());
  ForgetTemporary(tmp_);
}

Status VideoSink::Write(const cv::Mat& bgr) {
  if (bgr.cols != width_ || bgr.rows != height_ || bgr.type() != CV_8UC3) return InvalidArgument("frame size changed");
  if (y4m_) {
    // BT.601 limited range, the same conversion FFmpeg applies to the source.
    // Odd sizes are padded to even for the conversion; the file then holds the
    // luma cropped back and chroma planes of ceil(w/2) x ceil(h/2), as y4m wants.
    const int ew = (width_ + 1) & ~1, eh = (height_ + 1) & ~1;
    if (ew != width_ || eh != height_) {
      cv::copyMakeBorder(bgr, padded_, 0, eh - height_, 0, ew - width_, cv::BORDER_REPLICATE);
      cv::cvtColor(padded_, yuv_, cv::COLOR_BGR2YUV_I420);
    } else {
      cv::cvtColor(bgr, yuv_, cv::COLOR_BGR2YUV_I420);
    }
    std::fputs("FRAME\n", y4m_);
    bool ok = true;
    for (int y = 0; y < height_; ++y) ok &= std::fwrite(yuv_.data + size_t(y) * ew, 1, width_, y4m_) == size_t(width_);
    const size_t chroma = size_t(ew / 2) * (eh / 2);
    ok &= std::fwrite(yuv_.data + size_t(ew) * eh, 1, 2 * chroma, y4m_) == 2 * chroma;
    if (!ok) return IoError("cannot write " + path_);
  } else {
    writer_.write(bgr);
  }
  ++frames_;
  return Status::Ok();
}

Status VideoSink::Close() {
  if (y4m_) {
    bool ok = std::fflush(y4m_) == 0;
    ok &= std::fclose(y4m_) == 0;
    y4m_ = nullptr;
    if (!ok) return IoError("cannot write " + path_);
  }
  if (writer_.isOpened()) {
    writer_.release();
    // OpenCV's writer does not report a failed write (a full disk, a file
    // size limit): the file must read back with every frame.
    size_t read = 0;
    try {
      cv::VideoCapture back(tmp_, cv::CAP_FFMPEG);
      while (back.isOpened() && read <= frames_ && back.grab()) ++read;
    } catch (const cv::Exception&) {
      read = 0;
    }
    if (read != frames_) return IoError("cannot write " + path_ + ": the file does not read back whole");
  }
  const Status moved = MoveIntoPlace(tmp_, path_);
  ForgetTemporary(tmp_);
  KNOTCAST_RETURN_IF_ERROR(moved);
  closed_ = true;
  return Status::Ok();
}

Status WritePicture(const std::string& path, const cv::Mat& picture) {
  const std::string tmp = PartialPath(path);
  bool written = false;
  try {
    written = cv::imwrite(tmp, picture);
  } catch (const cv::Exception&) {
    written = false;  // an extension OpenCV has no writer for
  }
  if (!written) {
    std::remove(tmp.c_str());
    return IoError("cannot write " + path);
  }
  return MoveIntoPlace(tmp, path);
}

}  // namespace knotcast::demo
