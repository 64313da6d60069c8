//! See the module doc of [`super`]; filled in by issue 18's first increment.
