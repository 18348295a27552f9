# CARMD_SANITIZE and CARMD_FUZZ (top-level CMakeLists.txt): compile and link flags
# for every target. Owned by the sanitizer work; see docs/trust.md ("Sanitizers").
#
# CARMD_SANITIZE is one of:
#   ""                   no sanitizer (the product build)
#   "address,undefined"  ASan + UBSan (CI: scripts/sanitize.sh address,undefined)
#   "address"            ASan alone
#   "undefined"          UBSan alone
#   "thread"             TSan (scripts/sanitize.sh thread)
# The flags are added with add_compile_options/add_link_options here, before the
# add_subdirectory calls, so every target (libraries, bin/carmd, tests, bench)
# gets them. Works with g++-12 and clang++-14.
#
# CARMD_FUZZ's own flags (-fsanitize=fuzzer...) are set in fuzz/; they are not
# touched here.

set(_carmd_san "${CARMD_SANITIZE}")
string(REPLACE " " "" _carmd_san "${_carmd_san}")
string(TOLOWER "${_carmd_san}" _carmd_san)

if(_carmd_san STREQUAL "")
  return()
endif()

# Accept the documented spellings, in either order for address+undefined.
string(REPLACE "," ";" _carmd_san_list "${_carmd_san}")
list(REMOVE_DUPLICATES _carmd_san_list)
foreach(_s IN LISTS _carmd_san_list)
  if(NOT _s MATCHES "^(address|undefined|thread)$")
    message(FATAL_ERROR
      "CARMD_SANITIZE='${CARMD_SANITIZE}': unknown sanitizer '${_s}'. "
      "Use one of: address,undefined | address | undefined | thread (or empty).")
  endif()
endforeach()
if("thread" IN_LIST _carmd_san_list)
  list(LENGTH _carmd_san_list _n)
  if(_n GREATER 1)
    message(FATAL_ERROR
      "CARMD_SANITIZE='${CARMD_SANITIZE}': thread is built alone. TSan cannot "
      "share a process with ASan, and carmd's TSan build does not take UBSan "
      "either: build them in separate build directories (scripts/sanitize.sh: "
      "build-asan for address,undefined, build-tsan for thread).")
  endif()
endif()

if(NOT CMAKE_CXX_COMPILER_ID MATCHES "^(GNU|Clang)$")
  message(FATAL_ERROR
    "CARMD_SANITIZE needs GCC or Clang, not ${CMAKE_CXX_COMPILER_ID}.")
endif()

list(SORT _carmd_san_list)   # address;undefined
list(JOIN _carmd_san_list "," _carmd_san_flag)

set(_carmd_san_opts -fsanitize=${_carmd_san_flag} -fno-omit-frame-pointer)
if("undefined" IN_LIST _carmd_san_list)
  # A UBSan finding aborts the process (and so fails the test) instead of
  # printing a line and going on.
  list(APPEND _carmd_san_opts -fno-sanitize-recover=undefined)
endif()
if("address" IN_LIST _carmd_san_list)
  # Better stacks for use-after-return and in inlined code.
  list(APPEND _carmd_san_opts -fno-optimize-sibling-calls)
endif()

add_compile_options(${_carmd_san_opts})
add_link_options(-fsanitize=${_carmd_san_flag})
if("undefined" IN_LIST _carmd_san_list AND CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  # clang links the C++ part of the UBSan runtime (vptr check) only with this.
  add_link_options(-fsanitize-link-c++-runtime)
endif()
# Tests and scripts can tell which sanitizer the build has.
add_compile_definitions(CARMD_SANITIZE_BUILD="${_carmd_san_flag}")

message(STATUS "carmd: sanitizers: -fsanitize=${_carmd_san_flag}")
set(CARMD_SANITIZE_FLAG "${_carmd_san_flag}")
unset(_carmd_san)
unset(_carmd_san_list)
unset(_carmd_san_opts)
unset(_carmd_san_flag)
