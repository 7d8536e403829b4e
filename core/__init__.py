"""The ground floor: the contracts of files and command lines and the plumbing every other package stands on
(CPU pins, one-line errors, plugin loading, atomic writes, weights, the numpy network, result schema, the typed
infractions, provenance, the trainers' loop). It imports nothing else of the project."""

import core.cpu  # noqa: F401  (first: it pins the CPU code paths before numpy or torch load)
