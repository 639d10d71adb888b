#pragma once
// Training configurations: JSON objects checked against a stage's defaults. Every key a user gives
// must exist in the defaults with the same JSON type (numbers interchangeable); the resolved config
// (defaults with the user's values) is what a run directory records and a resume compares.
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace evn::train {

// defaults with `user` merged in; throws naming `source`, the key path and the expected type.
nlohmann::ordered_json merge_config(const nlohmann::ordered_json& defaults, const nlohmann::ordered_json& user,
                                    const std::string& source);
// Reads a JSON file (throws naming the file and the parse error).
nlohmann::ordered_json read_json_file(const std::string& path);
// Key paths ("optimizer.lr") whose values differ, keys present in only one included.
std::vector<std::string> config_differences(const nlohmann::ordered_json& a, const nlohmann::ordered_json& b);

}  // namespace evn::train
