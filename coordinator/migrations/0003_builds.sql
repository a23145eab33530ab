-- The build that evaluates a run (`identity`): its evaluator's and optimiser's source
-- digests and the machine's arithmetic. NULL for runs created before it was recorded,
-- which take the identity of the first build to resume them.
ALTER TABLE runs ADD COLUMN build TEXT;
