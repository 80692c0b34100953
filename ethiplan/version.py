"""The package version, in a module of its own: run folders record it, and the
package's ``__init__`` (which calls into the learner) can re-export it without an
import cycle between the two."""

__version__ = "0.1.0"
