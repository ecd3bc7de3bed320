// Errors as values: every fallible call in the library returns Status or
// Result<T>. No exception crosses the public API.
#ifndef KNOTCAST_STATUS_H_
#define KNOTCAST_STATUS_H_

#include <string>
#include <utility>
#include <variant>

namespace knotcast {

enum class StatusCode {
  kOk = 0,
  kInvalidArgument,  // the caller passed something out of range
  kCorrupt,          // input data does not parse or violates a limit
  kUnsupported,      // a newer version or a feature this build lacks
  kIoError,          // a file could not be read or written
  kOutOfRange,       // end of data
  kInternal,
};

class [[nodiscard]] Status {
 public:
  Status() = default;
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}
  static Status Ok() { return Status(); }

  bool ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& message() const { return message_; }

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
};

inline Status InvalidArgument(std::string m) { return Status(StatusCode::kInvalidArgument, std::move(m)); }
inline Status Corrupt(std::string m) { return Status(StatusCode::kCorrupt, std::move(m)); }
inline Status Unsupported(std::string m) { return Status(StatusCode::kUnsupported, std::move(m)); }
inline Status IoError(std::string m) { return Status(StatusCode::kIoError, std::move(m)); }

// A value or the Status that explains its absence.
template <typename T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}       // NOLINT: implicit by design
  Result(Status status) : v_(std::move(status)) {}  // NOLINT: must not be ok
  bool ok() const { return std::holds_alternative<T>(v_); }
  const Status& status() const {
    static const Status kOk;
    return ok() ? kOk : std::get<Status>(v_);
  }
  T& value() & { return std::get<T>(v_); }
  const T& value() const& { return std::get<T>(v_); }
  T&& value() && { return std::get<T>(std::move(v_)); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }

 private:
  std::variant<T, Status> v_;
};

#define KNOTCAST_RETURN_IF_ERROR(expr)      \
  do {                                      \
    ::knotcast::Status _st = (expr);        \
    if (!_st.ok()) return _st;              \
  } while (0)

}  // namespace knotcast

#endif  // KNOTCAST_STATUS_H_
