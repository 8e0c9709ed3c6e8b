//! Continuous-time algebraic Riccati equation by the ordered real Schur method.
