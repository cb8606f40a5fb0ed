// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file VoxelSubsample.h
 * @brief The passes after the refinement (edge collapses, flips, vertex relocation) on a
 * regular sublattice of the voxels, and the partition of all voxels by the mesh they leave.
 *
 * Those passes judge every change by the voxels of the cells it touches, so their time grows
 * with the voxels per cell. On a volume that is smooth at the voxel scale (a resampled or
 * oversampled one) a sublattice of the voxels tells the same as all of them: the passes then
 * run on the sublattice, and the final fit, the errors and the output come from all voxels
 * again (ReductionOptions::OptimizationVoxelStride).
 */
#ifndef tetracast_VoxelSubsample_h
#define tetracast_VoxelSubsample_h

#include "ReductionInternal.h"

namespace tetracast
{
namespace detail
{

/// Voxel (i, j, k) lies on the sublattice of @a stride: 1 every voxel, 2 those with i + j + k
/// even, 4 those with i + 2j + 3k a multiple of 4. Every row along i holds one voxel in
/// @a stride of its lattice.
inline bool OnLattice(int i, int j, int k, int stride)
{
  return stride == 2 ? ((i + j + k) & 1) == 0
                     : (stride == 4 ? ((i + 2 * j + 3 * k) & 3) == 0 : true);
}

/// How rough @a grid is at the voxel scale: the RMS, over the voxels with i + j + k odd whose six
/// face neighbours are all finite, of the difference between the voxel and the mean of those
/// neighbours, relative to the data range (times @a invRange, 1 / range). Small
/// for resampled or oversampled volumes (0.0019-0.0056 for the CT head, MRI and Colin27
/// resampled to 256^3), larger for scans at their native resolution (0.012-0.023). Summed per
/// slab in slab order: the same for any thread count.
double VoxelScaleRoughness(const VolumeGrid& grid, double invRange, const ParallelFor& pf);

/// Keeps the voxels of @a vox on the lattice of @a stride, each cell's in their order. The
/// cells' ranges (mesh.Begin / End), element systems (@a em, @a eb, @a ec) and value ranges
/// follow. The positions' array of all voxels goes to @a spare (PartitionAllVoxels reuses its
/// memory: touched again, not taken afresh), their values' array is freed.
void SubsampleVoxels(LeafMesh& mesh,
  VoxelSet& vox,
  int stride,
  const ParallelFor& pf,
  VoxelSet& spare,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec);

/// All finite voxels of @a grid, partitioned by the cells of @a mesh and in grid order within
/// each cell, into @a vox (values normalised as the bisection does: (f - fmin) * invRange,
/// clamped to [0, 1]), with mesh.Begin / End, the cells' element systems (@a em, @a eb, @a ec)
/// and value ranges. On entry
/// @a vox holds the lattice voxels of @a stride partitioned by @a mesh; every other voxel is
/// found by a walk through the cells from the cell of the nearest voxel of its row that has
/// one, so the result does not depend on the thread count. @a spare: the array
/// SubsampleVoxels set aside (its memory is used, then released). False only when the walks
/// meet an inconsistent mesh (a voxel no cell holds).
bool PartitionAllVoxels(const VolumeGrid& grid,
  double fmin,
  double invRange,
  int stride,
  LeafMesh& mesh,
  VoxelSet& vox,
  VoxelSet& spare,
  const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec);

} // namespace detail
} // namespace tetracast

#endif
