# Python extension modules over libblacklion (pybind11): one module per *_module.cpp file here,
# named _<stem> (tick_engine_module.cpp -> _tick_engine), built into build/cpp/python, where
# src/blacklion/native.py finds them. Adding a module touches only this folder.
file(GLOB BLACKLION_PY_MODULES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*_module.cpp")
foreach(src IN LISTS BLACKLION_PY_MODULES)
  get_filename_component(stem "${src}" NAME_WE)
  string(REGEX REPLACE "_module$" "" stem "${stem}")
  pybind11_add_module(_${stem} "${src}")
  target_link_libraries(_${stem} PRIVATE blacklion)
  target_include_directories(_${stem} PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/../src")
  target_compile_options(_${stem} PRIVATE -Wall -Wextra)
  set_target_properties(_${stem} PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}")
endforeach()
