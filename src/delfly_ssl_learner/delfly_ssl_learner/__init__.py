"""delfly_ssl_learner: self-supervised monocular distance learning (core library and nodes)."""
