#pragma once
// A shared library opened with dlopen when first needed (HDF5 in events/h5_api.cc, MPI in
// core/dist.cc): linked instead, its dependencies would be loaded by every evnexus process.
#include <string>

namespace evn {

class DynamicLibrary {
 public:
  // RTLD_NOW | RTLD_GLOBAL (plug-ins of these libraries link against their symbols); `needed_for`
  // says in the error what wanted it.
  DynamicLibrary(const std::string& path, const std::string& needed_for);
  // The symbol's address; throws naming the library and the symbol. global_first: look in the
  // process's global scope first (a program that also links the library holds copy-relocated
  // instances of its variables, the ones the library updates).
  void* symbol(const char* name, bool global_first = false) const;

 private:
  std::string path_;
  void* handle_ = nullptr;
};

}  // namespace evn
