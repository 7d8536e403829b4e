"""`fuser`: the TransFuser-style imitation agent."""
