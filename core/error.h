#pragma once
// One exception type for every public boundary check: "[op] what went wrong, with the values".
#include <sstream>
#include <stdexcept>
#include <string>

namespace evn {

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

namespace detail {
inline void append(std::ostringstream&) {}
template <class A, class... R>
void append(std::ostringstream& os, const A& a, const R&... r) {
  os << a;
  append(os, r...);
}
}  // namespace detail

// Builds the message from any streamable pieces: evn_fail("conv2d", "input has ", c, " channels").
template <class... A>
[[noreturn]] void fail(const char* op, const A&... parts) {
  std::ostringstream os;
  os << "[" << op << "] ";
  detail::append(os, parts...);
  throw Error(os.str());
}

}  // namespace evn

#define EVN_CHECK(cond, op, ...)          \
  do {                                    \
    if (!(cond)) ::evn::fail(op, __VA_ARGS__); \
  } while (0)
