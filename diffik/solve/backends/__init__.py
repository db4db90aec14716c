"""The solver backends: closed form, cascade of QPs (qpsolvers), hierarchical DAQP."""
