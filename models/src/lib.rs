//! GuidanceNet (in progress).
