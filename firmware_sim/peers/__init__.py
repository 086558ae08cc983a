"""What the loop is compared with: the implicit MPC solved online."""
