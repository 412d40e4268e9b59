"""sim — scenes: Cessna 172P 6-DOF flight, car and static scenes, ideal sensors, errors, render."""
