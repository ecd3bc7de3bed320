// `knotcast animate`: in-betweening in time and in a parameter space, and
// retargeting by parallel deformation (the paper's §2), as commands.
#ifndef KNOTCAST_DEMO_ANIMATE_COMMAND_H_
#define KNOTCAST_DEMO_ANIMATE_COMMAND_H_

#include <string>

#include "knotcast/rbf.h"

namespace knotcast::demo {

// argv[1] is "animate", argv[2] the subcommand.
int Animate(int argc, char** argv);

// "gaussian", "multiquadric", "inverse-multiquadric", "thin-plate", "cubic".
bool ParseKernel(const std::string& name, RbfKernel* kernel);

}  // namespace knotcast::demo

#endif  // KNOTCAST_DEMO_ANIMATE_COMMAND_H_
