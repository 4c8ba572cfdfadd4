//! placeholder: module pipeline (see DESIGN.md).
