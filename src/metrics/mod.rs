//! placeholder: module metrics (see DESIGN.md).
