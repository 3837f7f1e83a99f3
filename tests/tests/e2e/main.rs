//! End-to-end tests: they run the real `suture` binary.
