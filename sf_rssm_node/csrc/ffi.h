// What the C entry points of csrc/ share: the tensor test for our CPU kernels, and the one place where a C++
// exception becomes an error message for Rust.
#pragma once

#include <ATen/ATen.h>

#include <exception>
#include <string>

namespace sf_rssm {

inline bool cpu_float(const at::Tensor& t) { return t.device().is_cpu() && t.scalar_type() == at::kFloat; }

// The tensor `make()` returns, as a new at::Tensor for Rust to own, or null with the error's text in *error (valid
// until this thread's next call of the same entry point): no exception crosses into Rust.
template <typename Make>
at::Tensor* new_tensor_or_error(const char** error, const Make& make) {
  thread_local std::string message;
  try {
    return new at::Tensor(make());
  } catch (const std::exception& e) {
    message = e.what();
  } catch (...) {
    message = "an exception that is no std::exception";
  }
  *error = message.c_str();
  return nullptr;
}

}  // namespace sf_rssm
