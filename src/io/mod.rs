//! placeholder: module io (see DESIGN.md).
