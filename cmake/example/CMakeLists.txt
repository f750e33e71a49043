# Builds the gateway examples against fmsched with its CMake package:
#   cargo build --release
#   cmake -S cmake/example -B target/cmake-example && cmake --build target/cmake-example
cmake_minimum_required(VERSION 3.16)
project(fmsched_gateway C CXX)

list(APPEND CMAKE_PREFIX_PATH "${CMAKE_CURRENT_LIST_DIR}/..")
find_package(fmsched REQUIRED CONFIG PATHS "${CMAKE_CURRENT_LIST_DIR}/.." NO_DEFAULT_PATH)

set(CMAKE_C_STANDARD 11)
add_executable(gateway "${FMSCHED_ROOT}/examples/c/gateway.c")
target_link_libraries(gateway PRIVATE fmsched::fmsched)

add_executable(gateway_cpp "${FMSCHED_ROOT}/examples/cpp/gateway.cpp")
target_link_libraries(gateway_cpp PRIVATE fmsched::cpp)

if(TARGET fmsched::fmsched_static)
  add_executable(simulate_static "${FMSCHED_ROOT}/examples/c/simulate.c")
  target_link_libraries(simulate_static PRIVATE fmsched::fmsched_static)
endif()
