#include "pipeline.h"

#include <chrono>
#include <cstdio>
#include <fstream>
#include <set>

#include "knotcast/container.h"
#include "knotcast/decoder.h"
#include "video_io.h"

namespace knotcast::demo {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

FrameView ViewOf(const cv::Mat& m) {
  return FrameView{m.data, m.cols, m.rows, static_cast<std::ptrdiff_t>(m.step[0])};
}

}  // namespace

Status WriteTextFile(const std::string& path, const std::string& text) {
  const std::string tmp = PartialPath(path);
  AddTemporary(tmp);
  {
    std::ofstream f(tmp, std::ios::trunc);
    f << text << "\n";
    f.flush();
    if (!f) {
      std::remove(tmp.c_str());
      ForgetTemporary(tmp);
      return IoError("cannot write " + path);
    }
  }
  const Status moved = MoveIntoPlace(tmp, path);
  ForgetTemporary(tmp);
  return moved;
}

JsonObject EncodeStats::Json() const {
  JsonObject j;
  const size_t param_frames = this->param_frames();
  j.Add("frames", double(frames))
      .Add("width", width)
      .Add("height", height)
      .Add("fps_num", fps_num)
      .Add("fps_den", fps_den)
      .Add("duration_s", duration_s)
      .Add("bytes", double(bytes))
      .Add("kbps", kbps())
      .Add("keyframes", double(keyframes))
      .Add("keyframe_bytes", double(keyframe_bytes))
      .Add("updates", double(updates))
      .Add("update_bytes", double(update_bytes))
      .Add("switches", double(switches))
      .Add("views_reused", double(views_reused))
      .Add("param_bytes", double(param_bytes))
      .Add("param_bits_per_frame", param_frames ? param_bytes * 8.0 / param_frames : 0.0)
      .Add("knots", double(knots))
      .Add("fps", codec_seconds > 0 ? frames / codec_seconds : 0.0);
  if (face.width > 0) {
    JsonObject f;
    f.Add("x", face.x).Add("y", face.y).Add("width", face.width).Add("height", face.height);
    j.Add("face", f);
  }
  std::vector<JsonObject> pf;
  for (size_t i = 0; i < per_frame.size(); ++i) {
    JsonObject o;
    o.Add("frame", double(i)).Add("bytes", double(per_frame[i].bytes)).Add("keyframe", KeyframeReasonName(per_frame[i].keyframe));
    if (per_frame[i].view_update) o.Add("view_update", 1.0);
    if (per_frame[i].view_switch) o.Add("view_switch", 1.0);
    if (per_frame[i].picture_scale > 0) o.Add("picture_scale", double(per_frame[i].picture_scale));
    o.Add("error", per_frame[i].error).Add("knots", double(per_frame[i].knots));
    pf.push_back(o);
  }
  j.Add("per_frame", pf);
  return j;
}

JsonObject DecodeStats::Json() const {
  JsonObject j;
  j.Add("frames", double(frames))
      .Add("duration_s", duration_s)
      .Add("bytes", double(bytes))
      .Add("kbps", duration_s > 0 ? bytes * 8.0 / duration_s / 1000.0 : 0.0)
      .Add("fps", codec_seconds > 0 ? frames / codec_seconds : 0.0);
  return j;
}

// Below 8 kbit/s the knots' share of the budget grows: 48 knots alone cost
// about 1.5 kbit/s, so at 1 kbit/s 16 and at 2 kbit/s 32 keep the rate
// (megamind240: 1.99 and 2.26 kbit/s with 48 knots for targets 1 and 2).
int DefaultKnots(double kbps) {
  if (!(kbps > 0) || kbps >= 8) return 96;
  return kbps < 1.5 ? 16 : kbps < 2.5 ? 32 : 48;
}

Result<EncodeStats> EncodeFile(const std::string& input, const std::string& output, const EncodeOptions& opt,
                               const LiveRecords& live) {
  auto source = VideoSource::Open(input);
  if (!source.ok()) return source.status();
  VideoSource& src = *source.value();
  StreamInfo info;
  info.width = src.width();
  info.height = src.height();
  info.fps_num = src.fps_num();
  info.fps_den = src.fps_den();
  info.warp = opt.warp;

  TrackerConfig tc;
  tc.max_knots = opt.knots > 0 ? opt.knots : DefaultKnots(opt.kbps);
  tc.detect_face = opt.face;
  auto tracker = Tracker::Create(tc);
  if (!tracker.ok()) return tracker.status();
  EncoderConfig ec;
  ec.stream = info;
  ec.target_kbps = opt.kbps;
  ec.keyframe_quality = opt.quality;
  ec.keyframe_codec = opt.keyframe_codec;
  ec.view_updates = opt.view_updates;
  ec.tone_compensation = opt.tone;
  ec.view_candidates = opt.view_candidates;
  ec.view_ranking = opt.view_ranking;
  info.view_memory = static_cast<uint32_t>(opt.view_memory);
  ec.quant_step = opt.quant_step;
  ec.packet_interval = opt.packet_interval;
  ec.expected_duration_s = src.expected_frames() / info.fps();
  if (opt.rd_lambda >= 0) ec.knot_rd_lambda = opt.rd_lambda;
  ec.knot_bits_per_frame = opt.knot_bits;
  ec.face_weight = opt.face_weight;
  ec.knot_search_passes = opt.knot_search_passes;
  ec.predict_from_history = opt.history;
  if (opt.packet_rate > 0)
    ec.packet_interval = std::clamp(static_cast<int>(std::lround(info.fps() / opt.packet_rate)), 1, 16);
  info.inbetween = opt.inbetween_given ? opt.inbetween : DefaultInbetween(PacketInterval(ec));
  info.packet_interval = static_cast<uint32_t>(PacketInterval(ec));
  ec.stream = info;
  auto encoder = Encoder::Create(ec, tracker->get());
  if (!encoder.ok()) return encoder.status();
  std::unique_ptr<ContainerWriter> writer;
  if (!output.empty()) {
    auto w = ContainerWriter::Create(output, info);
    if (!w.ok()) return w.status();
    writer = std::move(w.value());
  } else if (!live) {
    return InvalidArgument("no output");
  }

  EncodeStats st;
  st.width = info.width;
  st.height = info.height;
  st.fps_num = info.fps_num;
  st.fps_den = info.fps_den;
  st.warning = tracker.value()->warning();
  if (!src.warning().empty()) st.warning += (st.warning.empty() ? "" : "; ") + src.warning();
  RecordFraming framing(info);
  std::set<uint32_t> reused_slot;  // slots whose present view was shown again
  auto store = [&](const std::vector<EncodedFrame>& records) -> Status {
    for (const EncodedFrame& e : records) {
      if (writer) KNOTCAST_RETURN_IF_ERROR(writer->Append(e.packet));
      const size_t framed = framing.Add(e.packet);
      st.per_frame.push_back(FrameStat{framed, e.keyframe, e.error, e.knots, e.view_update, e.view_switch, e.view_id,
                                       e.picture_scale});
      if (e.view_switch) {
        ++st.switches;
        // A view is reused when it is shown again; count each slot's view once
        // (a slot that takes a new view counts again).
        if (!reused_slot.count(e.view_id)) reused_slot.insert(e.view_id), ++st.views_reused;
      }
      if (e.keyframe != KeyframeReason::kNone || e.view_update) reused_slot.erase(e.view_id);
      if (e.keyframe != KeyframeReason::kNone) {
        ++st.keyframes;
        st.keyframe_bytes += framed;
      } else if (e.view_update) {
        ++st.updates;
        st.update_bytes += framed;
      } else {
        st.param_bytes += framed;
      }
      st.knots = std::max(st.knots, e.knots);
    }
    if (live) KNOTCAST_RETURN_IF_ERROR(live(info, records, encoder.value().get()));
    return Status::Ok();
  };
  cv::Mat frame;
  while (src.Read(&frame)) {
    const auto t0 = Clock::now();
    auto enc = encoder.value()->Encode(ViewOf(frame));
    st.codec_seconds += Seconds(t0, Clock::now());
    if (!enc.ok()) return enc.status();
    KNOTCAST_RETURN_IF_ERROR(store(enc.value()));
    if (st.face.width == 0) st.face = tracker.value()->face();
  }
  const auto t0 = Clock::now();
  auto rest = encoder.value()->Flush();
  st.codec_seconds += Seconds(t0, Clock::now());
  if (!rest.ok()) return rest.status();
  KNOTCAST_RETURN_IF_ERROR(store(rest.value()));
  st.frames = st.per_frame.size();
  if (st.frames == 0) return IoError("no frames in video " + input);
  if (writer) {
    AddTemporary(output + ".part");  // what ContainerWriter::Finish writes first
    const Status finished = writer->Finish();
    ForgetTemporary(output + ".part");
    KNOTCAST_RETURN_IF_ERROR(finished);
    st.bytes = writer->bytes();
  } else {
    st.bytes = 4 + FramedPacketSize(EncodeStreamHeader(info).size());
    for (const FrameStat& f : st.per_frame) st.bytes += f.bytes;
  }
  st.duration_s = st.frames * double(info.fps_den) / info.fps_num;
  return st;
}

Result<DecodeStats> DecodeFile(const std::string& input, const std::string& output, AvatarDriver* avatar) {
  auto reader = ContainerReader::Open(input);
  if (!reader.ok()) return reader.status();
  const StreamInfo& info = reader.value()->stream();
  if (info.frame_count == 0) return Corrupt(input + " holds no frames");
  auto decoder = Decoder::Create(info);
  if (!decoder.ok()) return decoder.status();
  auto sink = avatar ? VideoSink::Create(output, avatar->width(), avatar->height(), info.fps_num, info.fps_den)
                     : VideoSink::Create(output, info.width, info.height, info.fps_num, info.fps_den);
  if (!sink.ok()) return sink.status();
  DecodeStats st;
  std::vector<uint8_t> packet;
  for (;;) {
    auto more = reader.value()->Next(&packet);
    if (!more.ok()) return Status(more.status().code(), input + ": " + more.status().message());
    if (!more.value()) break;
    const auto t0 = Clock::now();
    Status s = decoder.value()->Decode(packet.data(), packet.size());
    const Image& pic = decoder.value()->picture();  // the picture is rendered here
    st.codec_seconds += Seconds(t0, Clock::now());
    if (!s.ok()) return Status(s.code(), input + ": frame " + std::to_string(st.frames) + ": " + s.message());
    const Image& shown = avatar ? avatar->Drive(*decoder.value()) : pic;
    const cv::Mat m(shown.height, shown.width, CV_8UC3, const_cast<uint8_t*>(shown.pixels.data()));
    KNOTCAST_RETURN_IF_ERROR(sink.value()->Write(m));
    ++st.frames;
  }
  KNOTCAST_RETURN_IF_ERROR(sink.value()->Close());
  st.bytes = reader.value()->file_bytes();
  st.duration_s = st.frames * double(info.fps_den) / info.fps_num;
  return st;
}

}  // namespace knotcast::demo
