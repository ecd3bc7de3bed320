// What a stream is: its header fields and the hard limits every reader checks.
#ifndef KNOTCAST_STREAM_H_
#define KNOTCAST_STREAM_H_

#include <cstdint>

namespace knotcast {

// Version of the bitstream this build writes; it reads this and older ones.
// Version 2 added knot refresh packets; version 3 motion predicted from the
// decoded history (the previous motion and the motion subspace), version 4
// view updates (an AV1 inter frame predicted from the picture shown),
// version 5 a memory of several views that knot packets switch between,
// version 6 a knot packet's span told against the stream's packet interval,
// the frames it spans implied in a .kc file, and its flags' initial
// probabilities set to how often they are used.
constexpr uint32_t kBitstreamVersion = 6;

// Hard limits: anything beyond them in a file or packet is corrupt.
constexpr int kMaxDimension = 8192;        // width and height, pixels
constexpr int kMinDimension = 16;
constexpr int kMaxKnots = 1024;            // tracked knots of one view
constexpr int kMaxBorderPerEdge = 64;
constexpr int kMaxViews = 64;             // views a receiver keeps (StreamInfo::view_memory)
constexpr uint32_t kMaxQuantStep = 64;     // 1/8 pixel units: 8 px
constexpr uint32_t kMaxPacketBytes = 16u << 20;
constexpr uint32_t kMaxFrameCount = 100000000;

// How the decoder warps a view: the piecewise-affine triangle mesh, or the
// thin-plate spline through the same knots (smooth across triangle seams).
enum class WarpKind : uint32_t { kMesh = 0, kThinPlateSpline = 1 };

// How the receiver moves the knots on the frames between two knot packets:
// on a straight line, or along a 1-D RBF in time (r^3 with a linear term: a
// natural cubic spline) through the two packets before and this one.
enum class InbetweenKind : uint32_t { kLinear = 0, kRbfTime = 1 };

struct StreamInfo {
  int width = 0;
  int height = 0;
  uint32_t fps_num = 30;   // frame rate fps_num / fps_den, both 1..1000000
  uint32_t fps_den = 1;
  uint32_t frame_count = 0;  // 0 when unknown (live)
  WarpKind warp = WarpKind::kMesh;
  InbetweenKind inbetween = InbetweenKind::kLinear;
  uint32_t version = kBitstreamVersion;  // of the bitstream; an encoder writes only the current one
  uint32_t view_memory = 16;  // views the receiver keeps, 1..kMaxViews (read as 1 before version 5): a view
                              // seen before (a blink, a smile, a pose) is shown again without its pixels
  uint32_t packet_interval = 0;  // version 6 on: the frames most knot packets span, 1..16, which then cost
                                 // a fraction of a bit; 0: none (read as 0 before version 6)

  double fps() const { return fps_den ? double(fps_num) / fps_den : 0.0; }
};

}  // namespace knotcast

#endif  // KNOTCAST_STREAM_H_
