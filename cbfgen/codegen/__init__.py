"""Code generation: the spec of what to emit (:mod:`.spec`), the printers (:mod:`.printers`)
and the template backends (:mod:`.render`)."""
from cbfgen.codegen.render import generate, generator_salt, templates_root
from cbfgen.codegen.spec import CodeSpec, build_spec

__all__ = ["generate", "generator_salt", "templates_root", "CodeSpec", "build_spec"]
