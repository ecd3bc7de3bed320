#include "knotcast/container.h"

#include <cstdio>
#include <fstream>
#include <iterator>

#include "knot_coding.h"
#include "knotcast.pb.h"

namespace knotcast {
namespace {

constexpr char kMagic[4] = {'K', 'N', 'C', 'T'};
constexpr size_t kMaxHeaderBytes = 4096;
constexpr uint64_t kMaxFileBytes = uint64_t{4} << 30;

void PutVarint(std::vector<uint8_t>* out, uint64_t v) {
  while (v >= 0x80) {
    out->push_back(static_cast<uint8_t>(v | 0x80));
    v >>= 7;
  }
  out->push_back(static_cast<uint8_t>(v));
}

// Reads a varint of at most 5 bytes (32 bits); false if truncated or too long.
bool GetVarint(const std::vector<uint8_t>& in, size_t* pos, uint32_t* value) {
  uint64_t v = 0;
  for (int i = 0; i < 5; ++i) {
    if (*pos >= in.size()) return false;
    const uint8_t b = in[(*pos)++];
    v |= uint64_t(b & 0x7F) << (7 * i);
    if (!(b & 0x80)) {
      if (v > 0xFFFFFFFFu) return false;
      *value = static_cast<uint32_t>(v);
      return true;
    }
  }
  return false;
}

size_t VarintSize(uint64_t v) {
  size_t n = 1;
  for (; v >= 0x80; v >>= 7) ++n;
  return n;
}

// Version 3 record kinds.
enum RecordKind : uint32_t { kWholePacket = 0, kBareParams = 1, kBareRefresh = 2, kEmptyRun = 3 };
// A run record holds at most this many empty records (one byte): a reader
// never makes more frames of a byte than that.
constexpr uint32_t kMaxEmptyRun = 31;
constexpr uint8_t kParamsTag = 0x12, kRefreshTag = 0x1A;  // Packet fields 2 and 3, length-delimited

// A packet that is exactly Packet{params} or Packet{knot_refresh}: its kind
// and where its payload starts; otherwise kWholePacket.
RecordKind BareKind(const std::vector<uint8_t>& packet, size_t* payload) {
  if (packet.size() < 2 || (packet[0] != kParamsTag && packet[0] != kRefreshTag)) return kWholePacket;
  size_t pos = 1;
  uint32_t len;
  if (!GetVarint(packet, &pos, &len) || len != packet.size() - pos || VarintSize(len) != pos - 1) return kWholePacket;
  *payload = pos;
  return packet[0] == kParamsTag ? kBareParams : kBareRefresh;
}

// Version 3 on: a record of kind 0 holding `size` bytes.
size_t WholeRecordSize(size_t size) { return VarintSize(uint64_t(size) << 2) + size; }

// How a non-empty packet is stored: its record kind, where the stored bytes
// start, and the frames the record stands for (version 6: a bare knot packet
// stands for its span; one whose span does not parse is stored whole).
struct RecordPlan {
  RecordKind kind = kWholePacket;
  size_t payload = 0;
  uint32_t span = 1;
};

RecordPlan PlanRecord(const std::vector<uint8_t>& packet, uint32_t version, uint32_t packet_interval) {
  RecordPlan plan;
  plan.kind = BareKind(packet, &plan.payload);
  if (plan.kind == kWholePacket || version < 6) return plan;
  auto span = PeekMotionSpan(packet.data() + plan.payload, packet.size() - plan.payload, version, packet_interval);
  if (!span.ok()) return RecordPlan{};
  plan.span = span.value();
  return plan;
}

}  // namespace

size_t FramedPacketSize(size_t size) { return VarintSize(size) + size; }

size_t RecordFraming::Add(const std::vector<uint8_t>& packet) {
  if (version_ < 3) return FramedPacketSize(packet.size());
  size_t extra = 0;
  if (implied_left_ > 0) {
    if (packet.empty()) {
      --implied_left_, ++implied_seen_;
      return 0;
    }
    // The span was cut short: its packet goes whole, its empty records as a run.
    extra = unbundled_extra_ + (implied_seen_ > 0 ? 1 : 0);
    implied_left_ = 0;
  }
  if (packet.empty()) {
    if (run_ == kMaxEmptyRun) run_ = 0;
    return ++run_ == 1 ? 1 : 0;
  }
  run_ = 0;
  const RecordPlan plan = PlanRecord(packet, version_, packet_interval_);
  const size_t len = packet.size() - plan.payload;
  const size_t cost = VarintSize(uint64_t(len) << 2 | plan.kind) + len;
  if (plan.span > 1) {
    implied_left_ = plan.span - 1, implied_seen_ = 0;
    unbundled_extra_ = WholeRecordSize(packet.size()) - cost;
  }
  return extra + cost;
}

Status ValidateStreamInfo(const StreamInfo& s) {
  if (s.width < kMinDimension || s.height < kMinDimension || s.width > kMaxDimension || s.height > kMaxDimension)
    return Corrupt("picture size " + std::to_string(s.width) + "x" + std::to_string(s.height) + " is out of range");
  if (s.fps_num < 1 || s.fps_den < 1 || s.fps_num > 1000000 || s.fps_den > 1000000 || s.fps() > 1000 || s.fps() < 0.1)
    return Corrupt("frame rate out of range");
  if (s.frame_count > kMaxFrameCount) return Corrupt("frame count out of range");
  if (s.warp != WarpKind::kMesh && s.warp != WarpKind::kThinPlateSpline) return Unsupported("unknown warp kind");
  if (s.inbetween != InbetweenKind::kLinear && s.inbetween != InbetweenKind::kRbfTime)
    return Unsupported("unknown in-betweening kind");
  if (s.version < 1 || s.version > kBitstreamVersion) return Unsupported("unknown bitstream version");
  if (s.view_memory < 1 || s.view_memory > uint32_t(kMaxViews))
    return Corrupt("view memory of " + std::to_string(s.view_memory) + " views is out of range");
  if (s.packet_interval > kMaxSpan || (s.version < 6 && s.packet_interval != 0))
    return Corrupt("packet interval of " + std::to_string(s.packet_interval) + " frames is out of range");
  return Status::Ok();
}

std::vector<uint8_t> EncodeStreamHeader(const StreamInfo& s) {
  wire::StreamHeader h;
  h.set_version(s.version);
  h.set_width(s.width);
  h.set_height(s.height);
  h.set_fps_num(s.fps_num);
  h.set_fps_den(s.fps_den);
  h.set_frame_count(s.frame_count);
  h.set_warp(static_cast<uint32_t>(s.warp));
  h.set_inbetween(static_cast<uint32_t>(s.inbetween));
  if (s.version >= 5) h.set_view_memory(s.view_memory);
  if (s.version >= 6) h.set_packet_interval(s.packet_interval);
  std::string bytes = h.SerializeAsString();
  return std::vector<uint8_t>(bytes.begin(), bytes.end());
}

Result<StreamInfo> DecodeStreamHeader(const uint8_t* data, size_t size) {
  wire::StreamHeader h;
  if (size > kMaxHeaderBytes || !h.ParseFromArray(data, static_cast<int>(size))) return Corrupt("stream header does not parse");
  if (h.version() == 0) return Corrupt("stream header has no version");
  if (h.version() > kBitstreamVersion)
    return Unsupported("bitstream version " + std::to_string(h.version()) + " is newer than this build reads (" +
                       std::to_string(kBitstreamVersion) + ")");
  if (h.width() > uint32_t(kMaxDimension) || h.height() > uint32_t(kMaxDimension))
    return Corrupt("picture size " + std::to_string(h.width()) + "x" + std::to_string(h.height()) + " is out of range");
  StreamInfo s;
  s.width = static_cast<int>(h.width());
  s.height = static_cast<int>(h.height());
  s.fps_num = h.fps_num();
  s.fps_den = h.fps_den();
  s.frame_count = h.frame_count();
  s.warp = static_cast<WarpKind>(h.warp());
  s.inbetween = static_cast<InbetweenKind>(h.inbetween());
  s.version = h.version();
  s.view_memory = s.version >= 5 ? h.view_memory() : 1;
  s.packet_interval = s.version >= 6 ? h.packet_interval() : 0;
  KNOTCAST_RETURN_IF_ERROR(ValidateStreamInfo(s));
  return s;
}

Result<std::unique_ptr<ContainerWriter>> ContainerWriter::Create(const std::string& path, const StreamInfo& stream) {
  KNOTCAST_RETURN_IF_ERROR(ValidateStreamInfo(stream));
  std::unique_ptr<ContainerWriter> w(new ContainerWriter());
  w->path_ = path;
  w->stream_ = stream;
  return w;
}

ContainerWriter::~ContainerWriter() = default;

Status ContainerWriter::Append(const std::vector<uint8_t>& packet) {
  if (packet.size() > kMaxPacketBytes) return InvalidArgument("packet larger than the limit");
  if (packets_ >= kMaxFrameCount) return InvalidArgument("more frames than a file may hold");
  ++packets_;
  if (stream_.version < 3) {
    PutVarint(&body_, packet.size());
    body_.insert(body_.end(), packet.begin(), packet.end());
    return Status::Ok();
  }
  if (!held_.empty()) {
    if (packet.empty()) {
      if (++held_empties_ == held_span_ - 1) FlushHeld(true);
      return Status::Ok();
    }
    FlushHeld(false);
  }
  if (packet.empty()) {
    if (run_ == kMaxEmptyRun) FlushRun();
    ++run_;
    return Status::Ok();
  }
  FlushRun();
  const RecordPlan plan = PlanRecord(packet, stream_.version, stream_.packet_interval);
  if (plan.span > 1) {
    held_ = packet, held_kind_ = plan.kind, held_payload_ = plan.payload, held_span_ = plan.span, held_empties_ = 0;
    return Status::Ok();
  }
  WriteRecord(plan.kind, packet.data() + plan.payload, packet.size() - plan.payload);
  return Status::Ok();
}

void ContainerWriter::WriteRecord(uint32_t kind, const uint8_t* data, size_t size) {
  PutVarint(&body_, uint64_t(size) << 2 | kind);
  body_.insert(body_.end(), data, data + size);
}

void ContainerWriter::FlushHeld(bool whole) {
  if (whole) {
    WriteRecord(held_kind_, held_.data() + held_payload_, held_.size() - held_payload_);
  } else {
    WriteRecord(kWholePacket, held_.data(), held_.size());
    run_ = held_empties_;  // at most kMaxSpan - 2: one run record
  }
  held_.clear();
  held_span_ = held_empties_ = 0;
}

void ContainerWriter::FlushRun() {
  if (run_ > 0) PutVarint(&body_, uint64_t(run_) << 2 | kEmptyRun);
  run_ = 0;
}

uint64_t ContainerWriter::bytes() const {
  StreamInfo s = stream_;
  s.frame_count = packets_;
  uint64_t pending = run_ > 0 ? VarintSize(uint64_t(run_) << 2 | kEmptyRun) : 0;
  if (!held_.empty())  // as Finish would write it now: whole, then the empty records seen
    pending = WholeRecordSize(held_.size()) + (held_empties_ > 0 ? 1 : 0);
  return sizeof(kMagic) + FramedPacketSize(EncodeStreamHeader(s).size()) + body_.size() + pending;
}

Status ContainerWriter::Finish() {
  if (!held_.empty()) FlushHeld(false);
  FlushRun();
  StreamInfo s = stream_;
  s.frame_count = packets_;
  std::vector<uint8_t> head(kMagic, kMagic + sizeof(kMagic));
  const std::vector<uint8_t> header = EncodeStreamHeader(s);
  PutVarint(&head, header.size());
  head.insert(head.end(), header.begin(), header.end());
  const std::string tmp = path_ + ".part";
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) return IoError("cannot write " + path_);
    f.write(reinterpret_cast<const char*>(head.data()), std::streamsize(head.size()));
    f.write(reinterpret_cast<const char*>(body_.data()), std::streamsize(body_.size()));
    f.flush();
    if (!f) {
      f.close();
      std::remove(tmp.c_str());
      return IoError("cannot write " + path_);
    }
  }
  if (std::rename(tmp.c_str(), path_.c_str()) != 0) {
    std::remove(tmp.c_str());
    return IoError("cannot write " + path_);
  }
  return Status::Ok();
}

Result<std::unique_ptr<ContainerReader>> ContainerReader::Open(const std::string& path) {
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) return IoError("cannot open " + path);
  const std::streamoff size = f.tellg();
  if (size < 0) return IoError("cannot read " + path);
  if (uint64_t(size) > kMaxFileBytes) return Corrupt(path + " is larger than the limit");
  std::vector<uint8_t> bytes(static_cast<size_t>(size));
  f.seekg(0);
  if (size > 0 && !f.read(reinterpret_cast<char*>(bytes.data()), size)) return IoError("cannot read " + path);
  return FromBytes(std::move(bytes), path);
}

Result<std::unique_ptr<ContainerReader>> ContainerReader::FromBytes(std::vector<uint8_t> bytes, const std::string& path) {
  if (uint64_t(bytes.size()) > kMaxFileBytes) return Corrupt(path + " is larger than the limit");
  std::unique_ptr<ContainerReader> r(new ContainerReader());
  r->data_ = std::move(bytes);
  if (r->data_.size() < sizeof(kMagic) || !std::equal(kMagic, kMagic + 4, r->data_.begin()))
    return Corrupt(path + " is not a knotcast file");
  size_t pos = sizeof(kMagic);
  uint32_t header_len;
  if (!GetVarint(r->data_, &pos, &header_len) || header_len > kMaxHeaderBytes || header_len > r->data_.size() - pos)
    return Corrupt(path + ": stream header is truncated or too long");
  auto info = DecodeStreamHeader(r->data_.data() + pos, header_len);
  if (!info.ok()) return Status(info.status().code(), path + ": " + info.status().message());
  r->stream_ = info.value();
  r->pos_ = pos + header_len;
  return r;
}

Result<bool> ContainerReader::Next(std::vector<uint8_t>* packet) {
  if (run_left_ > 0) {
    --run_left_;
    ++packets_read_;
    packet->clear();
    return true;
  }
  if (pos_ == data_.size()) {
    if (stream_.frame_count != 0 && packets_read_ != stream_.frame_count)
      return Corrupt("file is truncated: " + std::to_string(packets_read_) + " of " +
                     std::to_string(stream_.frame_count) + " frames");
    return false;
  }
  if (stream_.frame_count != 0 && packets_read_ >= stream_.frame_count)
    return Corrupt("file holds more packets than its header says");
  // A live file (no frame count) is held to what any file may hold; past
  // it, the checks below would wrap (found in review: endless runs).
  if (packets_read_ >= kMaxFrameCount) return Corrupt("file holds more frames than a file may hold");
  uint32_t head;
  if (!GetVarint(data_, &pos_, &head)) return Corrupt("file is truncated inside a packet length");
  uint32_t kind = kWholePacket, len = head;
  if (stream_.version >= 3) kind = head & 3, len = head >> 2;
  if (kind == kEmptyRun) {
    if (len == 0 || len > kMaxEmptyRun) return Corrupt("run of empty records of a length out of range");
    if (len > kMaxFrameCount - packets_read_ ||
        (stream_.frame_count != 0 && len > stream_.frame_count - packets_read_))
      return Corrupt("file holds more packets than its header says");
    packet->clear();
    run_left_ = len - 1;
    ++packets_read_;
    return true;
  }
  if (len > kMaxPacketBytes) return Corrupt("packet length " + std::to_string(len) + " exceeds the limit");
  if (len > data_.size() - pos_) return Corrupt("file is truncated inside a packet");
  packet->clear();
  uint32_t implied = 0;
  if (kind == kBareParams || kind == kBareRefresh) {  // put the protobuf wrapper back
    if (stream_.version >= 6) {
      auto span = PeekMotionSpan(data_.data() + pos_, len, stream_.version, stream_.packet_interval);
      if (!span.ok()) return Corrupt("knot record whose span does not parse");
      implied = span.value() - 1;
      if (implied >= kMaxFrameCount - packets_read_ ||
          (stream_.frame_count != 0 && implied >= stream_.frame_count - packets_read_))
        return Corrupt("file holds more packets than its header says");
    }
    packet->push_back(kind == kBareParams ? kParamsTag : kRefreshTag);
    PutVarint(packet, len);
  } else if (len == 0 && stream_.version >= 3) {
    return Corrupt("empty record outside a run");
  }
  packet->insert(packet->end(), data_.begin() + pos_, data_.begin() + pos_ + len);
  pos_ += len;
  ++packets_read_;
  run_left_ = implied;
  return true;
}

}  // namespace knotcast
