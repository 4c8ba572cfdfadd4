//! placeholder: module synth (see DESIGN.md).
