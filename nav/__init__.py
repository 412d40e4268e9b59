"""nav — navigation math shared by all hilnav packages.

Frames (ENU local level L; body B = X right wing, Y forward, Z up), the Earth model,
rotations, and the strapdown INS. SI units throughout; time stamps in integer ns.
"""
