# GoogleTest unit tests of the core, the test nodes for tests/test_cpp_interop.py, and the
# find_package(blacklion) consumer test.
find_package(GTest REQUIRED)
include(GoogleTest)

# Payload types only the tests use (the oscillator example's MassState).
blacklion_protoc(EXAMPLE_PROTO_SRCS blacklion/examples/v1/oscillator.proto)
add_library(blacklion_example_protos STATIC ${EXAMPLE_PROTO_SRCS})
target_include_directories(blacklion_example_protos PUBLIC "${BLACKLION_GEN_DIR}")
target_link_libraries(blacklion_example_protos PUBLIC protobuf::libprotobuf)

# shared test vectors (tests/vectors/, also checked by pytest)
get_filename_component(VECTORS_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../tests/vectors" ABSOLUTE)

add_executable(blacklion_tests
  test_machine.cpp
  test_wire.cpp
  test_node_core.cpp
  test_pair.cpp
  test_router.cpp
  test_vectors.cpp
  test_transport.cpp)
target_link_libraries(blacklion_tests PRIVATE blacklion blacklion_example_protos
  nlohmann_json::nlohmann_json GTest::gtest GTest::gtest_main)
target_compile_definitions(blacklion_tests PRIVATE BLACKLION_VECTORS_DIR="${VECTORS_DIR}")
target_compile_options(blacklion_tests PRIVATE -Wall -Wextra)
gtest_discover_tests(blacklion_tests)

# C++ nodes of the interop tests: --role reporter | viz | ground | broken-ground
add_executable(blacklion-test-node test_node.cpp)
target_link_libraries(blacklion-test-node PRIVATE blacklion blacklion_example_protos
  nlohmann_json::nlohmann_json)
target_compile_options(blacklion-test-node PRIVATE -Wall -Wextra)

# `cmake --install` into a scratch prefix, then configure, build and run a separate project
# that finds the library with find_package(blacklion).
add_test(NAME install_and_find_package
  COMMAND ${CMAKE_COMMAND}
    -DBUILD_DIR=${CMAKE_BINARY_DIR}
    -DPREFIX=${CMAKE_BINARY_DIR}/consumer/prefix
    -DCONSUMER_SRC=${CMAKE_CURRENT_SOURCE_DIR}/consumer
    -DCONSUMER_BUILD=${CMAKE_BINARY_DIR}/consumer/build
    -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.cmake)
