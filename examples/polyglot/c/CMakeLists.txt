# The C oscillator and listener nodes, built against an installed libblacklion found with pkg-config:
#   cmake --install build/cpp --prefix PREFIX
#   PKG_CONFIG_PATH=PREFIX/lib/pkgconfig cmake -S examples/polyglot/c -B build/polyglot/c
#   cmake --build build/polyglot/c
cmake_minimum_required(VERSION 3.25)
project(blacklion_c_oscillator C)
set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(BLACKLION_PROTO_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../../proto" CACHE PATH
    "The repository's proto/ folder")
option(BLACKLION_ASAN "Build with AddressSanitizer (leak checks)" OFF)

find_package(PkgConfig REQUIRED)
pkg_check_modules(BLACKLION REQUIRED IMPORTED_TARGET blacklion)
find_program(PROTOC protoc REQUIRED)

# The payload's types, for bl_load_types_file: generated at build time, never committed.
set(TYPES "${CMAKE_CURRENT_BINARY_DIR}/oscillator.binpb")
add_custom_command(
  OUTPUT "${TYPES}"
  COMMAND "${PROTOC}" -I "${BLACKLION_PROTO_DIR}" --include_imports
          "--descriptor_set_out=${TYPES}" blacklion/examples/v1/oscillator.proto
  DEPENDS "${BLACKLION_PROTO_DIR}/blacklion/examples/v1/oscillator.proto"
  VERBATIM)
add_custom_target(oscillator_types DEPENDS "${TYPES}")

# the oscillator (a sync node) and a listener
foreach(node oscillator listener)
  set(exe blacklion-c-${node})
  add_executable(${exe} ${node}.c)
  add_dependencies(${exe} oscillator_types)
  target_link_libraries(${exe} PRIVATE PkgConfig::BLACKLION)
  target_compile_definitions(${exe} PRIVATE "BL_TYPES_FILE=\"${TYPES}\"")
  # Python's arithmetic: IEEE doubles, each operation rounded (no fused multiply-add).
  target_compile_options(${exe} PRIVATE -Wall -Wextra -ffp-contract=off)
  set_target_properties(${exe} PROPERTIES BUILD_RPATH "${BLACKLION_LIBRARY_DIRS}")
  if(BLACKLION_ASAN)
    target_compile_options(${exe} PRIVATE -fsanitize=address -fno-omit-frame-pointer)
    target_link_options(${exe} PRIVATE -fsanitize=address)
  endif()
endforeach()
