// The .kc file: "KNCT", a varint-length StreamHeader, then varint-length
// packets, one per frame. Readers check every length against the limits in
// stream.h and the bytes actually present.
#ifndef KNOTCAST_CONTAINER_H_
#define KNOTCAST_CONTAINER_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "knotcast/status.h"
#include "knotcast/stream.h"

namespace knotcast {

// Bytes a packet of `size` bytes takes in the file, framing included.
size_t FramedPacketSize(size_t size);

// Collects the packets in memory and writes the whole file on Finish(), to a
// temporary name renamed into place, so no half-written file is ever left.
class ContainerWriter {
 public:
  static Result<std::unique_ptr<ContainerWriter>> Create(const std::string& path, const StreamInfo& stream);
  ~ContainerWriter();
  Status Append(const std::vector<uint8_t>& packet);
  // Writes the file with frame_count = packets appended.
  Status Finish();
  // Bytes the file has so far (header included), as it would be written now.
  uint64_t bytes() const;

 private:
  ContainerWriter() = default;
  std::string path_;
  StreamInfo stream_;
  std::vector<uint8_t> body_;
  uint32_t packets_ = 0;
};

class ContainerReader {
 public:
  static Result<std::unique_ptr<ContainerReader>> Open(const std::string& path);
  const StreamInfo& stream() const { return stream_; }
  // The next packet; false at the clean end of the file.
  Result<bool> Next(std::vector<uint8_t>* packet);
  uint64_t file_bytes() const { return data_.size(); }

 private:
  ContainerReader() = default;
  StreamInfo stream_;
  std::vector<uint8_t> data_;
  size_t pos_ = 0;
  uint32_t packets_read_ = 0;
};

// Serialised StreamHeader of `stream`, and its parse with every field checked.
std::vector<uint8_t> EncodeStreamHeader(const StreamInfo& stream);
Result<StreamInfo> DecodeStreamHeader(const uint8_t* data, size_t size);
Status ValidateStreamInfo(const StreamInfo& stream);

}  // namespace knotcast

#endif  // KNOTCAST_CONTAINER_H_
