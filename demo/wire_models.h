// Wire-frame 3-D models seen by a perspective camera, for the animation
// benchmarks: the true knots of any parameter are known, so what a network
// learned from a few examples can be measured everywhere else.
//
// - A head (the paper's Fig. 3): rotation about the vertical axis, 0-60
//   degrees, and an expression from astonishment (0: brows up, eyes wide, an
//   open round mouth) to anger (1: brows down and in, narrow eyes, a tight
//   mouth with its corners down). Features sit on an ellipsoid's front
//   surface; the nose tip stands out of it.
// - A cube (the paper's Appendix 2, Fig. 8) seen from any direction on a
//   sphere around it.
#ifndef KNOTCAST_DEMO_WIRE_MODELS_H_
#define KNOTCAST_DEMO_WIRE_MODELS_H_

#include <array>
#include <utility>
#include <vector>

#include "knotcast/image.h"

namespace knotcast::demo {

using WireEdges = std::vector<std::pair<int, int>>;

struct HeadCamera {
  int width = 320, height = 320;  // picture, pixels
  double distance = 4.0;          // camera to the head's centre, head units (the head is 2 tall)
  double focal = 400.0;           // pixels: the head is about 200 pixels tall
};

// The head's knots at `rotation_deg` and `expression` (0..1; values outside
// extrapolate the model).
std::vector<Knot> HeadKnots(double rotation_deg, double expression, const HeadCamera& camera = {});
const WireEdges& HeadEdges();
// The head's height in pixels, facing the camera: what knot errors are a share of.
double HeadSize(const HeadCamera& camera = {});

struct CubeCamera {
  int size = 64;          // square picture, pixels
  double distance = 5.0;  // camera to the cube's centre; the cube is 2 on a side
  double focal = 48.0;    // pixels
};

// The cube's eight corners seen from direction `from` (normalised here).
std::vector<Knot> CubeKnots(const std::array<double, 3>& from, const CubeCamera& camera = {});
const WireEdges& CubeEdges();

// Lines between knots (white, anti-aliased, `thickness` pixels) on black.
Image DrawWire(const std::vector<Knot>& knots, const WireEdges& edges, int width, int height, int thickness = 1);

// n directions spread evenly over the sphere (a Fibonacci lattice).
std::vector<std::array<double, 3>> SphereDirections(int n);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_WIRE_MODELS_H_
