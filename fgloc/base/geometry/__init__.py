"""Pure geometry shared by every package: SO(3), conics, cameras, geodetic frames."""
