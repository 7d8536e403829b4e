"""`safety`: the InterFuser-style agent with a safety controller."""
