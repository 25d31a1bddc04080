#include "core/types.h"

namespace headway {

absl::string_view CarryingModeName(CarryingMode mode) {
  switch (mode) {
    case CarryingMode::kHandheld:
      return "handheld";
    case CarryingMode::kCalling:
      return "calling";
    case CarryingMode::kSwinging:
      return "swinging";
    case CarryingMode::kPocket:
      return "pocket";
    case CarryingMode::kUnknown:
      break;
  }
  return "unknown";
}

bool ParseCarryingMode(absl::string_view name, CarryingMode* mode) {
  for (int i = 0; i < kNumCarryingModes; ++i) {
    const auto m = static_cast<CarryingMode>(i);
    if (CarryingModeName(m) == name) {
      *mode = m;
      return true;
    }
  }
  return false;
}

}  // namespace headway
