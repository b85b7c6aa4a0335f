# The M1 example, built from the generated folder alone:
#   cmake -S examples/c_controller -B build/c_controller && cmake --build build/c_controller
#   ./build/c_controller/m1_merge
# Point CBFGEN_OBJECTIVE_DIR at another copy of generated/m1 to build against it.
cmake_minimum_required(VERSION 3.13)
project(cbfgen_c_controller_example C)

set(CBFGEN_OBJECTIVE_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../generated/m1" CACHE PATH
    "the generated folder of objective m1")
add_subdirectory(${CBFGEN_OBJECTIVE_DIR} m1)

add_executable(m1_merge main.c)
set_target_properties(m1_merge PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_link_libraries(m1_merge PRIVATE m1)
