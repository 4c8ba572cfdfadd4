//! placeholder: module post (see DESIGN.md).
