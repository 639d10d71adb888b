#include "core/dynlib.h"

#include <dlfcn.h>

#include "core/error.h"

namespace evn {

DynamicLibrary::DynamicLibrary(const std::string& path, const std::string& needed_for) : path_(path) {
  handle_ = dlopen(path.c_str(), RTLD_NOW | RTLD_GLOBAL);  // never closed: its state lives as long as the process
  if (!handle_) fail("dlopen", path, " does not load (", needed_for, "): ", dlerror());
}

void* DynamicLibrary::symbol(const char* name, bool global_first) const {
  void* p = global_first ? dlsym(RTLD_DEFAULT, name) : nullptr;
  if (!p) p = dlsym(handle_, name);
  if (!p) fail("dlopen", path_, ": no symbol ", name);
  return p;
}

}  // namespace evn
