"""C code generation: a shared renderer (:mod:`.render`) and one module per artefact
(:mod:`.observer`; the MPC law and the supervisor follow the same pattern)."""

from .render import banner, canonical_json, environment, input_hash, write_directory

__all__ = ["banner", "canonical_json", "environment", "input_hash", "write_directory"]
