//! End-to-end and interoperability tests for suture. The tests live in `tests/e2e/`; they run the
//! real `suture` binary (built by cargo for this workspace) in a temporary directory.
#![deny(missing_docs)]
