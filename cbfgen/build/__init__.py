"""Building objectives: the on-disk cache (:mod:`.cache`), the C build and its ctypes binding
(:mod:`.shared_library`) and the compiled objective callable from Python (:mod:`.compiled`)."""
from cbfgen.build.cache import (
                                cache_root,
                                compile_human_models,
                                compile_objective,
                                generate_code,
                                internal_errors,
                                write_atomically,
)
from cbfgen.build.compiled import CompiledObjective, StateError
from cbfgen.build.shared_library import C_FLAGS, BuildError, bind_abi, build_shared_library, info_structure

__all__ = ["compile_objective", "compile_human_models", "CompiledObjective", "StateError", "BuildError",
           "generate_code", "internal_errors", "write_atomically", "build_shared_library", "cache_root", "C_FLAGS",
           "info_structure", "bind_abi"]
