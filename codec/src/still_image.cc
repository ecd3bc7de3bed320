#include "still_image.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <aom/aom_decoder.h>
#include <aom/aom_encoder.h>
#include <aom/aomcx.h>
#include <aom/aomdx.h>
#include <memory>
#include <string>
#include <opencv2/imgproc.hpp>
#include <webp/decode.h>
#include <webp/encode.h>

namespace knotcast {
namespace {

// The picture as 4:2:0 planes, padded to even sides for OpenCV's conversion
// (AV1 itself codes the odd sides).
cv::Mat ToI420(const Image& image) {
  const cv::Mat bgr(image.height, image.width, CV_8UC3, const_cast<uint8_t*>(image.pixels.data()));
  cv::Mat even;
  cv::copyMakeBorder(bgr, even, 0, image.height % 2, 0, image.width % 2, cv::BORDER_REPLICATE);
  cv::Mat yuv;
  cv::cvtColor(even, yuv, cv::COLOR_BGR2YUV_I420);
  return yuv;  // (h + h % 2) * 3 / 2 rows of (w + w % 2) bytes: Y, then U, then V
}

struct AomCodecDeleter {  // an encoder or a decoder
  void operator()(aom_codec_ctx_t* c) const {
    aom_codec_destroy(c);
    delete c;
  }
};
using AomCodec = std::unique_ptr<aom_codec_ctx_t, AomCodecDeleter>;
struct AomImageDeleter {
  void operator()(aom_image_t* i) const { aom_img_free(i); }
};

// Copies the picture into an I420 aom_image_t of its size.
void FillAomImage(const Image& image, aom_image_t* img) {
  const cv::Mat yuv = ToI420(image);
  const int ew = yuv.cols, eh = yuv.rows * 2 / 3;
  const int cw = (image.width + 1) / 2, ch = (image.height + 1) / 2;
  for (int y = 0; y < image.height; ++y)
    std::memcpy(img->planes[0] + y * img->stride[0], yuv.data + size_t(y) * ew, size_t(image.width));
  const uint8_t* u = yuv.data + size_t(ew) * eh;
  const uint8_t* v = u + size_t(ew / 2) * (eh / 2);
  for (int y = 0; y < ch; ++y) {
    std::memcpy(img->planes[1] + y * img->stride[1], u + size_t(y) * (ew / 2), size_t(cw));
    std::memcpy(img->planes[2] + y * img->stride[2], v + size_t(y) * (ew / 2), size_t(cw));
  }
}

// Refuses a decoded frame unless it is width x height, 8-bit 4:2:0.
Status CheckAomFrame(const aom_image_t* img, int width, int height) {
  if (!img) return Corrupt("picture does not decode");
  if (int64_t(img->d_w) != width || int64_t(img->d_h) != height) return Corrupt("picture has the wrong size");
  if (img->fmt != AOM_IMG_FMT_I420 || img->bit_depth != 8 || img->monochrome)
    return Corrupt("picture is not 8-bit 4:2:0");
  return Status::Ok();
}

// The decoded frame as BGR, refused as CheckAomFrame() does.
Result<Image> ImageFromAom(const aom_image_t* img, int width, int height) {
  KNOTCAST_RETURN_IF_ERROR(CheckAomFrame(img, width, height));
  const int ew = width + width % 2, eh = height + height % 2;
  const int cw = (width + 1) / 2, ch = (height + 1) / 2;
  cv::Mat yuv(eh * 3 / 2, ew, CV_8UC1);
  for (int y = 0; y < eh; ++y) {
    uint8_t* row = yuv.ptr(y);
    std::memcpy(row, img->planes[0] + std::min(y, height - 1) * img->stride[0], size_t(width));
    if (ew > width) row[width] = row[width - 1];
  }
  uint8_t* u = yuv.data + size_t(ew) * eh;
  uint8_t* v = u + size_t(ew / 2) * (eh / 2);
  for (int y = 0; y < ch; ++y) {
    std::memcpy(u + size_t(y) * cw, img->planes[1] + y * img->stride[1], size_t(cw));
    std::memcpy(v + size_t(y) * cw, img->planes[2] + y * img->stride[2], size_t(cw));
  }
  cv::Mat bgr;
  cv::cvtColor(yuv, bgr, cv::COLOR_YUV2BGR_I420);
  Image out(width, height);
  for (int y = 0; y < height; ++y) std::memcpy(out.row(y), bgr.ptr(y), static_cast<size_t>(width) * 3);
  return out;
}

// Appends what the encoder has emitted since the last call.
void DrainAom(aom_codec_ctx_t* enc, std::vector<uint8_t>* out) {
  aom_codec_iter_t it = nullptr;
  while (const aom_codec_cx_pkt_t* pkt = aom_codec_get_cx_data(enc, &it)) {
    if (pkt->kind != AOM_CODEC_CX_FRAME_PKT) continue;
    const auto* b = static_cast<const uint8_t*>(pkt->data.frame.buf);
    out->insert(out->end(), b, b + pkt->data.frame.sz);
  }
}

// Drops a leading temporal delimiter OBU (type 2, no payload): two bytes a
// lone picture does not need.
void DropTemporalDelimiter(std::vector<uint8_t>* d) {
  if (d->size() >= 2 && (((*d)[0] >> 3) & 15) == 2 && (*d)[1] == 0) d->erase(d->begin(), d->begin() + 2);
}

int QuantiserOf(int quality) { return std::clamp(63 - (63 * (std::clamp(quality, 1, 100) - 1) + 49) / 99, 0, 63); }

// Moves an encoder started by StartAv1Encoder with `cfg` to another fixed
// quantiser, from its next frame on.
Status SetAv1Quantiser(aom_codec_ctx_t* enc, aom_codec_enc_cfg_t* cfg, int quantiser) {
  cfg->rc_min_quantizer = cfg->rc_max_quantizer = static_cast<unsigned>(quantiser);
  if (aom_codec_enc_config_set(enc, cfg) != AOM_CODEC_OK ||
      aom_codec_control(enc, AOME_SET_CQ_LEVEL, quantiser) != AOM_CODEC_OK)
    return Status(StatusCode::kInternal, "AV1 encoder refuses a new quantiser");
  return Status::Ok();
}

// An AV1 encoder of one thread at a fixed quantiser; `adjust` sets what its
// use needs beyond that; `cfg_out`, if given, gets the configuration (for
// SetAv1Quantiser).
template <typename Adjust>
Result<AomCodec> StartAv1Encoder(unsigned usage, int width, int height, int quantiser, int speed, Adjust adjust,
                                 aom_codec_enc_cfg_t* cfg_out = nullptr) {
  aom_codec_enc_cfg_t cfg;
  if (aom_codec_enc_config_default(aom_codec_av1_cx(), &cfg, usage) != AOM_CODEC_OK)
    return Status(StatusCode::kInternal, "AV1 encoder: no default configuration");
  cfg.g_w = static_cast<unsigned>(width);
  cfg.g_h = static_cast<unsigned>(height);
  cfg.g_threads = 1;
  cfg.g_lag_in_frames = 0;
  cfg.rc_end_usage = AOM_Q;
  cfg.rc_min_quantizer = cfg.rc_max_quantizer = static_cast<unsigned>(quantiser);
  cfg.g_timebase = {1, 30};
  adjust(&cfg);
  AomCodec enc(new aom_codec_ctx_t{});
  if (aom_codec_enc_init(enc.get(), aom_codec_av1_cx(), &cfg, 0) != AOM_CODEC_OK) {
    delete enc.release();  // nothing to destroy
    return Status(StatusCode::kInternal, "AV1 encoder does not start");
  }
  if (aom_codec_control(enc.get(), AOME_SET_CPUUSED, speed) != AOM_CODEC_OK ||
      aom_codec_control(enc.get(), AOME_SET_CQ_LEVEL, quantiser) != AOM_CODEC_OK)
    return Status(StatusCode::kInternal, "AV1 encoder refuses its settings");
  if (cfg_out) *cfg_out = cfg;
  return enc;
}

// Codes `img` (with `flags`), then with `flush` flushes the encoder (the
// last frame it codes), and appends what comes out to `out` without its
// leading temporal delimiter.
Status EncodeFrame(aom_codec_ctx_t* enc, const aom_image_t* img, aom_codec_pts_t pts, aom_enc_frame_flags_t flags,
                   bool flush, std::vector<uint8_t>* out) {
  std::vector<uint8_t> coded;
  for (int pass = 0; pass < (flush ? 2 : 1); ++pass) {  // the frame, then the flush
    if (aom_codec_encode(enc, pass == 0 ? img : nullptr, pts, 1, pass == 0 ? flags : 0) != AOM_CODEC_OK)
      return Status(StatusCode::kInternal, std::string("AV1 encoder failed: ") + aom_codec_error(enc));
    DrainAom(enc, &coded);
  }
  DropTemporalDelimiter(&coded);
  out->insert(out->end(), coded.begin(), coded.end());
  return Status::Ok();
}

Result<std::vector<uint8_t>> EncodeAv1(const Image& image, int quality) {
  auto enc = StartAv1Encoder(AOM_USAGE_ALL_INTRA, image.width, image.height, QuantiserOf(quality), kAv1Speed,
                             [](aom_codec_enc_cfg_t* cfg) { cfg->g_limit = 1; });  // one frame: the still-picture header
  if (!enc.ok()) return enc.status();
  std::unique_ptr<aom_image_t, AomImageDeleter> img(
      aom_img_alloc(nullptr, AOM_IMG_FMT_I420, unsigned(image.width), unsigned(image.height), 32));
  if (!img) return Status(StatusCode::kInternal, "AV1 encoder: out of memory");
  FillAomImage(image, img.get());
  std::vector<uint8_t> out;
  KNOTCAST_RETURN_IF_ERROR(EncodeFrame(enc.value().get(), img.get(), 0, 0, true, &out));
  if (out.empty()) return Status(StatusCode::kInternal, "AV1 encoder produced nothing");
  return out;
}

// The frames in `data` when it is a sequence of complete OBUs, each with its
// size; -1 when it is not, kOtherSequence when it holds a sequence header
// other than *sequence_header (below). A picture holds exactly one frame, never a clip
// (an update's set-up at most kMaxSetupFrames): libaom decodes every frame
// it is given, so without this one packet could hold thousands of small
// frames and cost seconds.
// Every sequence header must be the same bytes as *sequence_header (the
// first one found sets it when it is empty): the picture size is checked on
// the first before anything is decoded, and libaom would follow a second of
// another size (found in review: an 8192x8192 frame from 766 bytes of a
// view update's set-up, decoded before its size was refused).
constexpr int kOtherSequence = -2;
int CountFrames(const std::vector<uint8_t>& data, std::vector<uint8_t>* sequence_header) {
  size_t pos = 0;
  int frames = 0;
  while (pos < data.size()) {
    const size_t start = pos;
    const uint8_t header = data[pos++];
    const int type = (header >> 3) & 15;
    const bool extension = header & 4, has_size = header & 2;
    if ((header & 0x81) != 0 || !has_size) return -1;  // forbidden bit, reserved bit; sizes required
    if (extension) {
      if (pos >= data.size()) return -1;
      ++pos;
    }
    uint64_t size = 0;
    int shift = 0;
    for (;;) {  // leb128, at most 8 bytes
      if (pos >= data.size() || shift > 56) return -1;
      const uint8_t b = data[pos++];
      size |= uint64_t(b & 0x7f) << shift;
      shift += 7;
      if (!(b & 0x80)) break;
    }
    if (size > data.size() - pos) return -1;
    pos += size_t(size);
    if (type == 1) {
      const std::vector<uint8_t> obu(data.begin() + std::ptrdiff_t(start), data.begin() + std::ptrdiff_t(pos));
      if (sequence_header->empty()) *sequence_header = obu;
      else if (obu != *sequence_header) return kOtherSequence;
    }
    switch (type) {
      case 1: case 2: case 4: case 5: case 15: break;  // sequence header, delimiter, tile group, metadata, padding
      case 3: case 6: ++frames; break;                 // frame header, frame
      default: return -1;
    }
    if (frames > 64) return -1;
  }
  return frames;
}


// A decoder that has decoded `data`, a sequence header and a frame of
// width x height. The size is read from the sequence header first, so data
// of the wrong size is refused before the decoder allocates anything for it.
// *sequence_header: the sequence header the data holds (all of its must be
// the same), when given.
Result<AomCodec> Av1DecoderOf(const std::vector<uint8_t>& data, int width, int height, const std::string& what,
                              int max_frames = 1, std::vector<uint8_t>* sequence_header = nullptr) {
  std::vector<uint8_t> own;
  std::vector<uint8_t>* header = sequence_header ? sequence_header : &own;
  header->clear();
  const int frames = CountFrames(data, header);
  if (frames == kOtherSequence) return Corrupt(what + " holds a second AV1 sequence");
  if (frames < 1 || frames > max_frames) return Corrupt(what + (max_frames == 1 ? " is not one AV1 picture" : " holds too many AV1 frames"));
  aom_codec_stream_info_t info{};
  if (aom_codec_peek_stream_info(aom_codec_av1_dx(), data.data(), data.size(), &info) != AOM_CODEC_OK)
    return Corrupt(what + " is not AV1");
  if (int64_t(info.w) != width || int64_t(info.h) != height) return Corrupt(what + " has the wrong size");
  aom_codec_dec_cfg_t cfg{};
  cfg.threads = 1;
  cfg.allow_lowbitdepth = 1;
  AomCodec dec(new aom_codec_ctx_t{});
  if (aom_codec_dec_init(dec.get(), aom_codec_av1_dx(), &cfg, 0) != AOM_CODEC_OK) {
    delete dec.release();
    return Status(StatusCode::kInternal, "AV1 decoder does not start");
  }
  if (aom_codec_decode(dec.get(), data.data(), data.size(), nullptr) != AOM_CODEC_OK)
    return Corrupt(what + " does not decode");
  return dec;
}

Result<Image> DecodeAv1(const std::vector<uint8_t>& data, int width, int height) {
  auto decoder = Av1DecoderOf(data, width, height, "keyframe picture");
  if (!decoder.ok()) return decoder.status();
  aom_codec_ctx_t* dec = decoder.value().get();
  aom_codec_iter_t it = nullptr;
  auto out = ImageFromAom(aom_codec_get_frame(dec, &it), width, height);
  if (!out.ok()) return Corrupt("keyframe " + out.status().message());
  return out;
}

// The slot the extra reference goes in (the rest hold the main reference).
constexpr int kExtraSlots[kMaxExtraReferences] = {7};

// The references both sides predict from: the main one in every slot but
// the extra references' (whichever slot the frame header names, it holds
// what the other side put there). Sides padded to multiples of 8 already.
template <typename Ctx>
Status SetReferences(Ctx* ctx, const Image& reference, const std::vector<Image>& extras) {
  Status st;
  for (int slot = 0; slot < 8 && st.ok(); ++slot) {
    const Image* picture = &reference;
    for (size_t k = 0; k < extras.size() && k < kMaxExtraReferences; ++k)
      if (kExtraSlots[k] == slot) picture = &extras[k];
    av1_ref_frame_t ref{};
    if (!aom_img_alloc(&ref.img, AOM_IMG_FMT_I420, unsigned(picture->width), unsigned(picture->height), 32))
      return Status(StatusCode::kInternal, "AV1: out of memory");
    FillAomImage(*picture, &ref.img);
    ref.idx = slot;
    if (aom_codec_control(ctx, AV1_SET_REFERENCE, &ref) != AOM_CODEC_OK) st = Corrupt("AV1 reference not accepted");
    aom_img_free(&ref.img);
  }
  return st;
}

Status CheckExtras(const Image& reference, const std::vector<Image>& extras) {
  if (extras.size() > kMaxExtraReferences) return InvalidArgument("update: too many extra references");
  for (const Image& e : extras)
    if (e.width != reference.width || e.height != reference.height)
      return InvalidArgument("update: an extra reference differs in size");
  return Status::Ok();
}


// libaom copies a reference into its frame buffers only at sides that are
// multiples of 8 (its buffers' alignment): inter pictures are coded at the
// picture's size rounded up, the edges repeated, and cropped after decoding.
int Align8(int v) { return (v + 7) & ~7; }

Image PadTo8(const Image& a) {
  const int w = Align8(a.width), h = Align8(a.height);
  if (w == a.width && h == a.height) return a;
  Image b(w, h);
  for (int y = 0; y < h; ++y) {
    const uint8_t* src = a.row(std::min(y, a.height - 1));
    std::memcpy(b.row(y), src, size_t(a.width) * 3);
    for (int x = a.width; x < w; ++x) std::memcpy(b.row(y) + 3 * x, src + 3 * (a.width - 1), 3);
  }
  return b;
}

std::vector<Image> PadAllTo8(const std::vector<Image>& pictures) {
  std::vector<Image> out;
  for (const Image& p : pictures) out.push_back(PadTo8(p));
  return out;
}

Image Crop(const Image& a, int width, int height) {
  if (a.width == width && a.height == height) return a;
  Image b(width, height);
  for (int y = 0; y < height; ++y) std::memcpy(b.row(y), a.row(y), size_t(width) * 3);
  return b;
}

}  // namespace

Result<InterPicture> EncodeInter(const Image& reference_picture, const Image& target_picture, int quality,
                                 const std::vector<Image>& extra_references) {
  if (target_picture.empty() || reference_picture.width != target_picture.width ||
      reference_picture.height != target_picture.height)
    return InvalidArgument("update: reference and target differ in size");
  KNOTCAST_RETURN_IF_ERROR(CheckExtras(reference_picture, extra_references));
  if (int64_t(target_picture.width) * target_picture.height > kMaxInterPixels)
    return InvalidArgument("update: picture too large");
  const Image reference = PadTo8(reference_picture), target = PadTo8(target_picture);
  // Realtime, error resilient, no keyframes but the set-up. The set-up is
  // coded at the coarsest quantiser whatever the update's quality (its
  // pictures are replaced by the references; only its headers count), so one
  // picture size always has one set-up and a receiver that holds it is not
  // sent it again (139 bytes at 240x176, resent with nearly every update
  // while it followed the update's quality).
  aom_codec_enc_cfg_t cfg;
  auto enc = StartAv1Encoder(
      AOM_USAGE_REALTIME, target.width, target.height, kSetupQuantiser, kAv1InterSpeed,
      [](aom_codec_enc_cfg_t* c) {
        c->g_error_resilient = 1;
        c->kf_mode = AOM_KF_DISABLED;
      },
      &cfg);
  if (!enc.ok()) return enc.status();
  aom_codec_ctx_t* e = enc.value().get();
  std::unique_ptr<aom_image_t, AomImageDeleter> img(
      aom_img_alloc(nullptr, AOM_IMG_FMT_I420, unsigned(target.width), unsigned(target.height), 32));
  if (!img) return Status(StatusCode::kInternal, "AV1 encoder: out of memory");
  // The setup: a flat mid-grey keyframe (its content is replaced by the reference).
  for (int p = 0; p < 3; ++p) {
    const int h = p == 0 ? target.height : (target.height + 1) / 2, w = p == 0 ? target.width : (target.width + 1) / 2;
    for (int y = 0; y < h; ++y) std::memset(img->planes[p] + y * img->stride[p], 128, size_t(w));
  }
  InterPicture out;
  KNOTCAST_RETURN_IF_ERROR(EncodeFrame(e, img.get(), 0, AOM_EFLAG_FORCE_KF, false, &out.setup));
  // After a keyframe every slot shares one buffer: flat frames that refresh
  // the golden and then the altref slot alone give slot 7 one of its own,
  // for the extra reference (measured: libaom then predicts from slots 0
  // and 7).
  KNOTCAST_RETURN_IF_ERROR(EncodeFrame(e, img.get(), 1, AOM_EFLAG_NO_UPD_LAST | AOM_EFLAG_NO_UPD_ARF, false, &out.setup));
  KNOTCAST_RETURN_IF_ERROR(EncodeFrame(e, img.get(), 2, AOM_EFLAG_NO_UPD_LAST | AOM_EFLAG_NO_UPD_GF, false, &out.setup));
  KNOTCAST_RETURN_IF_ERROR(SetReferences(e, reference, PadAllTo8(extra_references)));
  KNOTCAST_RETURN_IF_ERROR(SetAv1Quantiser(e, &cfg, QuantiserOf(quality)));
  FillAomImage(target, img.get());
  // The main reference as the last frame, the extra one behind golden or altref.
  aom_enc_frame_flags_t flags = AOM_EFLAG_NO_REF_LAST2 | AOM_EFLAG_NO_REF_LAST3 | AOM_EFLAG_NO_REF_BWD | AOM_EFLAG_NO_REF_ARF2;
  if (extra_references.empty()) flags |= AOM_EFLAG_NO_REF_GF | AOM_EFLAG_NO_REF_ARF;
  KNOTCAST_RETURN_IF_ERROR(EncodeFrame(e, img.get(), 3, flags, true, &out.frame));
  if (out.setup.empty() || out.frame.empty()) return Status(StatusCode::kInternal, "AV1 encoder produced nothing");
  return out;
}

Result<Image> DecodeInter(const std::vector<uint8_t>& setup, const std::vector<uint8_t>& frame,
                          const Image& reference_picture, const std::vector<Image>& extra_references) {
  if (setup.empty() || frame.empty()) return Corrupt("update without picture data");
  if (reference_picture.empty() || int64_t(reference_picture.width) * reference_picture.height > kMaxInterPixels)
    return Corrupt("update: picture too large");
  if (!CheckExtras(reference_picture, extra_references).ok()) return Corrupt("update: bad extra references");
  const Image reference = PadTo8(reference_picture);
  std::vector<uint8_t> sequence_header;
  auto decoder = Av1DecoderOf(setup, reference.width, reference.height, "update set-up", kMaxSetupFrames,
                              &sequence_header);
  if (!decoder.ok()) return decoder.status();
  // The frame may repeat the set-up's sequence header, never bring another.
  const int frames = sequence_header.empty() ? -1 : CountFrames(frame, &sequence_header);
  if (frames == kOtherSequence) return Corrupt("update picture holds a second AV1 sequence");
  if (frames != 1) return Corrupt("update picture is not one AV1 frame");
  aom_codec_ctx_t* dec = decoder.value().get();
  {
    aom_codec_iter_t it = nullptr;
    const Status first = CheckAomFrame(aom_codec_get_frame(dec, &it), reference.width, reference.height);
    if (!first.ok()) return Corrupt("update set-up: " + first.message());
    while (aom_codec_get_frame(dec, &it)) {
    }
  }
  KNOTCAST_RETURN_IF_ERROR(SetReferences(dec, reference, PadAllTo8(extra_references)));
  if (aom_codec_decode(dec, frame.data(), frame.size(), nullptr) != AOM_CODEC_OK)
    return Corrupt("update picture does not decode");
  aom_codec_iter_t it = nullptr;
  auto out = ImageFromAom(aom_codec_get_frame(dec, &it), reference.width, reference.height);
  if (!out.ok()) return Corrupt("update " + out.status().message());
  return Crop(out.value(), reference_picture.width, reference_picture.height);
}

Result<std::vector<uint8_t>> EncodeStill(const Image& image, int quality, StillCodec codec) {
  if (image.empty()) return InvalidArgument("empty picture");
  if (codec == StillCodec::kAv1) return EncodeAv1(image, quality);
  // libwebp's lossy BGR encoder: the call OpenCV's imencode(".webp") makes
  // for such a picture, so the bytes are those of the builds that went
  // through OpenCV, without OpenCV's image-file module and all it loads.
  if (image.width > WEBP_MAX_DIMENSION || image.height > WEBP_MAX_DIMENSION)
    return InvalidArgument("picture too large for WebP");
  uint8_t* coded = nullptr;
  const size_t size = WebPEncodeBGR(image.pixels.data(), image.width, image.height, image.width * 3,
                                    static_cast<float>(std::clamp(quality, 1, 100)), &coded);
  if (size == 0 || coded == nullptr) {
    WebPFree(coded);
    return Status(StatusCode::kInternal, "WebP encoder failed");
  }
  std::vector<uint8_t> out(coded, coded + size);
  WebPFree(coded);
  return out;
}

Result<std::vector<uint8_t>> EncodeStillToSize(const Image& image, size_t max_bytes, int* quality, StillCodec codec) {
  // Size grows about exponentially with quality: search on log(size) by
  // secant steps from the caller's guess, keeping the best fit found, at most
  // kProbes encodes (a keyframe search is most of an encoder's time otherwise).
  constexpr int kProbes = 5;
  int lo_q = 0, hi_q = 101;                // fits at lo_q, does not fit at hi_q
  double lo_log = 0, hi_log = 0;
  std::vector<uint8_t> best;
  int q = std::clamp(quality && *quality > 0 ? *quality : 50, 1, 100);
  const double target_log = std::log(double(std::max<size_t>(max_bytes, 1)));
  for (int probe = 0; probe < kProbes && hi_q - lo_q > 1; ++probe) {
    auto r = EncodeStill(image, q, codec);
    if (!r.ok()) return r.status();
    const double l = std::log(double(std::max<size_t>(r->size(), 1)));
    if (r->size() <= max_bytes) {
      lo_q = q, lo_log = l, best = std::move(r.value());
    } else {
      hi_q = q, hi_log = l;
    }
    if (hi_q - lo_q <= 1) break;
    int next;
    if (lo_q > 0 && hi_q <= 100) {
      next = lo_q + static_cast<int>(std::lround((target_log - lo_log) / (hi_log - lo_log + 1e-9) * (hi_q - lo_q)));
    } else if (lo_q == 0) {
      next = q - std::max(4, q / 2);  // too big: come down fast
    } else {
      next = q + std::max(4, (100 - q) / 3);
    }
    q = std::clamp(next, lo_q + 1, hi_q - 1);
  }
  if (lo_q == 0) {
    auto r = EncodeStill(image, 1, codec);
    if (!r.ok()) return r.status();
    best = std::move(r.value());
    lo_q = 1;
  }
  if (quality) *quality = lo_q;
  return best;
}

namespace {

// The picture size a WebP file declares, read from its header alone, so that
// a picture of the wrong size is refused before any memory goes to decoding it.
bool WebPSize(const std::vector<uint8_t>& d, int* width, int* height) {
  if (d.size() < 30 || std::memcmp(d.data(), "RIFF", 4) != 0 || std::memcmp(d.data() + 8, "WEBP", 4) != 0) return false;
  const uint8_t* c = d.data() + 12;
  auto le16 = [&](size_t o) { return int(d[o]) | int(d[o + 1]) << 8; };
  auto le24 = [&](size_t o) { return int(d[o]) | int(d[o + 1]) << 8 | int(d[o + 2]) << 16; };
  if (std::memcmp(c, "VP8 ", 4) == 0) {  // lossy: start code, then 14-bit width and height
    if (d[23] != 0x9d || d[24] != 0x01 || d[25] != 0x2a) return false;
    *width = le16(26) & 0x3FFF;
    *height = le16(28) & 0x3FFF;
  } else if (std::memcmp(c, "VP8L", 4) == 0) {  // lossless: signature, then 14-bit width-1 and height-1
    if (d[20] != 0x2f) return false;
    const uint32_t bits = uint32_t(d[21]) | uint32_t(d[22]) << 8 | uint32_t(d[23]) << 16 | uint32_t(d[24]) << 24;
    *width = int(bits & 0x3FFF) + 1;
    *height = int((bits >> 14) & 0x3FFF) + 1;
  } else if (std::memcmp(c, "VP8X", 4) == 0) {  // extended: 24-bit canvas width-1 and height-1
    *width = le24(24) + 1;
    *height = le24(27) + 1;
  } else {
    return false;
  }
  return true;
}

}  // namespace

Result<Image> DecodeStill(const std::vector<uint8_t>& data, uint32_t codec, int width, int height) {
  if (codec >= kStillCodecCount) return Unsupported("unknown still-image codec");
  if (data.empty()) return Corrupt("keyframe without picture data");
  if (codec == static_cast<uint32_t>(StillCodec::kAv1)) return DecodeAv1(data, width, height);
  int declared_w = 0, declared_h = 0;
  if (!WebPSize(data, &declared_w, &declared_h)) return Corrupt("keyframe picture is not WebP");
  if (declared_w != width || declared_h != height) return Corrupt("keyframe picture has the wrong size");
  // libwebp reads the whole header again; an animation is not a picture.
  WebPBitstreamFeatures features;
  if (WebPGetFeatures(data.data(), data.size(), &features) != VP8_STATUS_OK || features.has_animation)
    return Corrupt("keyframe picture does not decode");
  if (features.width != width || features.height != height) return Corrupt("keyframe picture has the wrong size");
  Image img(width, height);
  if (!WebPDecodeBGRInto(data.data(), data.size(), img.pixels.data(), img.pixels.size(), width * 3))
    return Corrupt("keyframe picture does not decode");
  return img;
}

namespace {

cv::Mat MatOf(const Image& img) {
  return cv::Mat(img.height, img.width, CV_8UC3, const_cast<uint8_t*>(img.pixels.data()));
}

Image ImageOf(const cv::Mat& m) {
  Image img(m.cols, m.rows);
  for (int y = 0; y < m.rows; ++y) std::memcpy(img.row(y), m.ptr(y), static_cast<size_t>(m.cols) * 3);
  return img;
}

// Bit-exact on every platform, so encoder and decoder hold the same view.
Image Enlarge(const Image& small, int width, int height) {
  if (small.width == width && small.height == height) return small;
  cv::Mat big;
  cv::resize(MatOf(small), big, cv::Size(width, height), 0, 0, cv::INTER_LINEAR_EXACT);
  return ImageOf(big);
}

// Below this quality a smaller picture is worth trying; from this one a larger.
constexpr int kTrySmallerBelowQuality = 30;
constexpr int kTryLargerFromQuality = 70;
// A WebP picture of middling quality (about 30) takes this many bytes a pixel.
constexpr double kStartBytesPerPixel = 0.045;
constexpr int kMinScaledSide = 32;

}  // namespace

// 1 - SSIM of the luma (Gaussian 11x11 window, sigma 1.5): the codec is judged
// by SSIM, and at these rates SSIM and squared error disagree on how much
// sharpness is worth.
// Measured at most 360 pixels wide, which ranks candidates just as well.
double Dissimilarity(const Image& a, const Image& b) {
  cv::Mat ga, gb;
  cv::cvtColor(MatOf(a), ga, cv::COLOR_BGR2GRAY);
  cv::cvtColor(MatOf(b), gb, cv::COLOR_BGR2GRAY);
  if (ga.cols > 360) {
    const double f = 360.0 / ga.cols;
    cv::resize(ga, ga, cv::Size(), f, f, cv::INTER_AREA);
    cv::resize(gb, gb, cv::Size(), f, f, cv::INTER_AREA);
  }
  ga.convertTo(ga, CV_32F);
  gb.convertTo(gb, CV_32F);
  const cv::Size win(11, 11);
  const double sigma = 1.5, c1 = 6.5025, c2 = 58.5225;  // (0.01 * 255)^2, (0.03 * 255)^2
  cv::Mat mu_a, mu_b, aa, bb, ab;
  cv::GaussianBlur(ga, mu_a, win, sigma);
  cv::GaussianBlur(gb, mu_b, win, sigma);
  cv::GaussianBlur(ga.mul(ga), aa, win, sigma);
  cv::GaussianBlur(gb.mul(gb), bb, win, sigma);
  cv::GaussianBlur(ga.mul(gb), ab, win, sigma);
  const cv::Mat mu_ab = mu_a.mul(mu_b), mu_aa = mu_a.mul(mu_a), mu_bb = mu_b.mul(mu_b);
  const cv::Mat num = (2 * mu_ab + c1).mul(2 * (ab - mu_ab) + c2);
  const cv::Mat den = (mu_aa + mu_bb + c1).mul((aa - mu_aa) + (bb - mu_bb) + c2);
  cv::Mat ssim;
  cv::divide(num, den, ssim);
  return 1.0 - cv::mean(ssim)[0];
}

int ScaledSize(int size, int scale) { return (size + scale - 1) / scale; }

Image Shrink(const Image& picture, int scale) {
  if (scale <= 1) return picture;
  const int w = ScaledSize(picture.width, scale), h = ScaledSize(picture.height, scale);
  Image out(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const int y0 = y * scale, y1 = std::min(picture.height, y0 + scale);
      const int x0 = x * scale, x1 = std::min(picture.width, x0 + scale);
      const int count = (y1 - y0) * (x1 - x0);
      for (int c = 0; c < 3; ++c) {
        int sum = 0;
        for (int yy = y0; yy < y1; ++yy)
          for (int xx = x0; xx < x1; ++xx) sum += picture.row(yy)[3 * xx + c];
        out.row(y)[3 * x + c] = static_cast<uint8_t>((sum + count / 2) / count);
      }
    }
  return out;
}

Image EnlargePicture(const Image& small, int width, int height) { return Enlarge(small, width, height); }

Result<CodedPicture> EncodePicture(const Image& picture, size_t max_bytes, PictureHint* hint, StillCodec codec) {
  // Start at the scale that won last time and move one scale at a time:
  // smaller while the budget forces a low quality, larger while it allows a
  // high one; stop when a step does not help. Two or three searches at most.
  const auto allowed = [&](int scale) {
    return scale >= 1 && scale <= kMaxImageScale &&
           (scale == 1 || std::min(ScaledSize(picture.width, scale), ScaledSize(picture.height, scale)) >= kMinScaledSide);
  };
  int scale = 1;
  if (hint && hint->quality > 0 && allowed(hint->scale)) {
    scale = hint->scale;
  } else {
    // No history: the scale at which the budget buys about kStartBytesPerPixel.
    const double pixels = double(picture.width) * picture.height;
    while (allowed(scale + 1) && pixels / (scale * scale) * kStartBytesPerPixel > double(max_bytes)) ++scale;
  }
  int direction = 0;  // +1: trying smaller pictures, -1: larger
  CodedPicture best;
  double best_error = -1;
  int quality = hint ? hint->quality : 0;
  for (int tries = 0; tries < kMaxImageScale; ++tries) {
    Image small;
    if (scale == 1) {
      small = picture;
    } else {
      cv::Mat m;
      cv::resize(MatOf(picture), m, cv::Size(ScaledSize(picture.width, scale), ScaledSize(picture.height, scale)), 0, 0,
                 cv::INTER_AREA);
      small = ImageOf(m);
    }
    int q = quality;
    auto bytes = EncodeStillToSize(small, max_bytes, &q, codec);
    if (!bytes.ok()) return bytes.status();
    auto decoded = DecodePicture(bytes.value(), static_cast<uint32_t>(codec), scale, picture.width,
                                 picture.height);
    if (!decoded.ok()) return decoded.status();
    const double error = Dissimilarity(decoded.value(), picture);
    // A picture that fits the budget beats one that does not; then the closest wins.
    const bool fits = bytes->size() <= max_bytes, best_fits = best.bytes.size() <= max_bytes;
    if (best_error < 0 || (fits && !best_fits) || (fits == best_fits && error < best_error)) {
      best_error = error;
      best.bytes = std::move(bytes.value());
      best.scale = scale;
      best.quality = q;
    } else if (fits) {
      break;  // the step did not help: the one before was best
    }
    if (direction == 0) direction = q < kTrySmallerBelowQuality ? 1 : (q >= kTryLargerFromQuality ? -1 : 0);
    if (direction == 0 || !allowed(scale + direction)) break;
    scale += direction;
    // A picture a scale smaller (larger) takes about a quarter (four times) the bytes at one quality.
    quality = std::clamp(direction > 0 ? q * 2 + 10 : q / 2, 1, 100);
  }
  if (hint) *hint = PictureHint{best.quality, best.scale};
  return best;
}

Result<Image> DecodePicture(const std::vector<uint8_t>& data, uint32_t codec, int scale, int width, int height) {
  if (scale < 1 || scale > kMaxImageScale) return Corrupt("keyframe picture scale out of range");
  auto small = DecodeStill(data, codec, ScaledSize(width, scale), ScaledSize(height, scale));
  if (!small.ok()) return small.status();
  return Enlarge(small.value(), width, height);
}

}  // namespace knotcast
