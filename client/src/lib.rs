//! Tandem client: wire types, client API and deadline monitor (in progress).
