//! Strategies: trajectory abstraction, feature scoring, symmetry detection,
//! categories, trajectory distances, clustering. (Not built yet.)
