//! Unit tests of the flow kernels against their references.
