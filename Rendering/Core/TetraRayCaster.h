// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file TetraRayCaster.h
 * @brief VTK-free core of vtkTetraRayCastMapper: cell-to-cell ray casting of linear tetrahedra.
 *
 * Implements section 2 and 3 of Lürig, Grosso, Ertl, "Implicit Adaptive Volume Ray-Casting":
 * per-tetrahedron interpolation coefficients (eq. 1-2) and face planes are precomputed
 * (PreparedMesh), each ray enters the mesh through a boundary face and walks from face to face
 * through the neighbour table; every cell segment is integrated (trapezoid rule, or exactly with
 * respect to the transfer function's control points), so the step size is the cell itself.
 *
 * The VTK class converts the grid, the transfer functions and the camera into the plain
 * structures below, calls RenderImage() and draws the returned RGBA buffer.
 */
#ifndef tetracast_TetraRayCaster_h
#define tetracast_TetraRayCaster_h

#include <cstddef>
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

namespace tetracast
{

/// Runs body(begin, end) over [0, n) in chunks, possibly on several threads (see
/// AdaptiveReduction.h); empty means serial. Output must not depend on the split. An exception
/// thrown by body must reach the caller (not end a worker thread), so that Build() and
/// RenderImage() can report it.
using ParallelFor = std::function<void(
  std::int64_t n, std::int64_t grain, const std::function<void(std::int64_t, std::int64_t)>& body)>;

/// Raw tetrahedral mesh: arrays are only read during PreparedMesh::Build().
struct TetMeshInput
{
  std::int64_t NumberOfPoints = 0;
  const double* Points = nullptr; ///< 3 per point
  std::int64_t NumberOfTets = 0;
  const std::int64_t* Tets = nullptr; ///< 4 point ids per tetrahedron, any orientation
  const double* Scalars = nullptr;    ///< 1 per point; NaN marks "no data" (transparent)
  /// 1 per tetrahedron instead of Scalars (which is then ignored): the field is constant in
  /// every cell, as VTK's projected tetrahedra mapper renders cell data. Composite rendering
  /// and maximum intensity are exact for it; shading uses the gradients of the linear
  /// interpolant of the vertex means of the cell values, weighted by cell volume (and needs
  /// PreparedMesh::Build's gradients); iso-surfaces need point scalars.
  const double* CellScalars = nullptr;
  /// PreparedMesh stores the cells in the Morton order of their centroids (faster walks:
  /// neighbours near in memory); true keeps the input's order (tests compare the two).
  bool KeepCellOrder = false;
};

enum class OpacityConvention
{
  Exponential = 0, ///< vtkVolumeProperty / image ray casters: tau = -ln(1 - alpha) / unit
  Linear = 1       ///< VTK's unstructured ray integrators: tau = alpha / unit
};

enum class IntegrationMode
{
  Trapezoid = 0,  ///< paper: transfer function at entry/exit face only, trapezoid rule
  StiffAware = 1, ///< split at transfer-function nodes, exact optical depth (default)
  Reference = 2   ///< very fine sub-stepping; the converged reference for error measurement
};

enum class BlendMode
{
  Composite = 0,
  MaximumIntensity = 1,
  IsoSurface = 2
};

/**
 * Transfer functions, piecewise linear in the scalar between sorted nodes. The VTK layer adds
 * extra nodes where VTK's own functions are not linear (midpoint/sharpness, log scale).
 * Opacity is the opacity accumulated over UnitDistance (vtkVolumeProperty's convention).
 */
struct TransferFunction
{
  std::vector<double> ColorX;
  std::vector<float> ColorRGB; ///< 3 per color node, in [0,1]
  std::vector<double> OpacityX;
  std::vector<float> OpacityY; ///< 1 per opacity node, in [0,1]
  bool ClampColor = true;      ///< outside the node range: end value (true) or black (false)
  bool ClampOpacity = true;    ///< outside the node range: end value (true) or 0 (false)
  double UnitDistance = 1.0;   ///< > 0
  OpacityConvention Convention = OpacityConvention::Exponential;
  /// Gradient opacity (vtkVolumeProperty's gradient opacity function): a cell's extinction is
  /// multiplied by this piecewise-linear function (outside its nodes its end values, or 0
  /// without ClampGradientOpacity; clamped to [0, 1]) of the magnitude G =
  /// min(GradientOpacityScale |grad f|, GradientOpacityMaxMagnitude), where grad f is the
  /// cell's gradient (constant in a linear cell, so the factor is exact) in scalar units per
  /// length of the mesh's coordinates (not those of RenderSettings::MeshToWorld: VTK's image
  /// mappers, too, ignore the vtkVolume's matrix there). VTK's image mappers multiply each
  /// sample's opacity by the factor; for short samples that is this, without depending on a
  /// sample distance. Cell scalars have no gradient inside a cell: G = 0. Empty nodes, or 1 at
  /// every node: no gradient opacity. Not used by MaximumIntensity and IsoSurface.
  std::vector<double> GradientOpacityX;
  std::vector<float> GradientOpacityY; ///< 1 per node
  bool ClampGradientOpacity = true;
  double GradientOpacityScale = 1.0;   ///< > 0, finite (a length: VTK's image mappers use the
                                       ///< mean voxel spacing)
  /// > 0 (may be infinite; VTK's image mappers clamp at a quarter of the scalar range).
  double GradientOpacityMaxMagnitude = std::numeric_limits<double>::infinity();
};

/// A directional light; direction points from the scene towards the light, in the coordinates
/// RenderSettings::MeshToWorld maps to (the mesh's own when that is the identity).
struct Light
{
  double Direction[3] = { 0.0, 0.0, 1.0 };
  double Color[3] = { 1.0, 1.0, 1.0 }; ///< colour times intensity
};

struct Shading
{
  bool Enabled = false; ///< shade direct volume rendering (iso-surfaces are always shaded)
  double Ambient = 0.1;
  double Diffuse = 0.7;
  double Specular = 0.2;
  double SpecularPower = 10.0;
  std::vector<Light> Lights; ///< empty: a headlight along the view direction
};

class ActiveRegion;

struct RenderSettings
{
  int Width = 0;
  int Height = 0;
  /// Maps normalised device coordinates [-1,1]^3 to world (row-major 4x4, column vectors).
  /// Pixel (i, j), j = 0 at the bottom, has NDC x = 2 (i + 0.5) / Width - 1, likewise y; the
  /// ray runs from NDC z = -1 (near plane) to z = +1 (far plane).
  double InverseViewProjection[16] = { 0 };
  /// Linear part (row-major 3x3) of the map from the mesh's coordinates (those above) to the
  /// coordinates lengths and angles are measured in: a vtkVolume's scale and rotation. Optical
  /// depth is measured in them (TransferFunction::UnitDistance is a length there), the normals
  /// of shading are transformed by its inverse transpose, light directions are given in them.
  /// The identity (the default) measures in the mesh's coordinates. Must be invertible.
  double MeshToWorld[9] = { 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0 };
  /// Optional depth buffer of opaque geometry (Width*Height, window depth in [0,1], 1 = far):
  /// rays stop there. May be null.
  const float* Depth = nullptr;
  /// Optional output (Width*Height): distance in mesh coordinates from the pixel's near-plane
  /// point to the first iso-surface hit (IsoSurface) or to the start of the first cell piece
  /// with non-zero opacity (Composite); +infinity where nothing was hit and for
  /// MaximumIntensity. May be null.
  float* FirstHitDistance = nullptr;

  BlendMode Blend = BlendMode::Composite;
  IntegrationMode Integration = IntegrationMode::StiffAware;
  double EarlyRayTerminationThreshold = 0.99; ///< accumulated opacity; >= 1 disables
  /// Hard bound on cell steps per ray (a safety net against inconsistent meshes; a ray that
  /// reaches it stops and is counted in RenderStats::StepLimitRays). 0 = automatic
  /// (2 * tetrahedra + 4096); a smaller positive value caps it further.
  std::int64_t MaxStepsPerRay = 0;
  /// Adaptive image refinement (after Levoy, "Volume rendering by adaptive refinement", 1990).
  /// 0 (the default) casts one ray per pixel. A positive value casts rays on every 4th pixel of
  /// every 4th row first, then refines in two levels (lattice spacing 2, then 1): a pixel whose
  /// already computed neighbours at the current spacing (its 2 neighbours along a row or column,
  /// or the 4 diagonal ones) all exist and differ by at most this value (a quarter of it at
  /// spacing 2) in every RGBA channel (premultiplied, [0,1]) takes their mean instead of a ray;
  /// otherwise it is traced. Features
  /// narrower than the lattice spacing between agreeing rays can be missed: the report measures
  /// the error this adds. The image does not depend on the number of threads.
  double ImageRefinementTolerance = 0.0;
  /// Clipping planes, 4 values (a, b, c, d) per plane in mesh coordinates: only the part of
  /// space where a x + b y + c z + d >= 0 for every plane is rendered (the convention of
  /// vtkAbstractMapper::GetClippingPlaneInDataCoords). Each ray is cut to the interval the planes
  /// leave, exactly; a ray that starts inside the mesh there is located like a camera inside it.
  std::vector<double> ClipPlanes;

  std::vector<double> IsoValues;    ///< for BlendMode::IsoSurface
  std::vector<double> IsoOpacities; ///< one per iso value (constant surface opacity)
  Shading Shade;

  /// Optional empty-space skipping: the cells this render can see and the boundary between
  /// them and the rest (ActiveRegion). Used only when it was built for this mesh, blend mode,
  /// opacity function and iso values (otherwise ignored: RenderStats::SkippedEmptySpace says
  /// which). The image is the same as without it, up to rounding. May be null.
  const ActiveRegion* Skip = nullptr;

  ParallelFor For; ///< threads over image tiles
};

struct RenderStats
{
  std::int64_t Rays = 0;          ///< rays cast (one per pixel unless pixels were interpolated)
  /// Pixels interpolated from their neighbours (RenderSettings::ImageRefinementTolerance);
  /// Rays + InterpolatedPixels = Width * Height.
  std::int64_t InterpolatedPixels = 0;
  std::int64_t RaysHit = 0;       ///< rays that entered the mesh at least once
  std::int64_t CellSteps = 0;     ///< cell segments integrated
  /// Mesh entries through the boundary (several per ray for non-convex meshes); with skipping,
  /// entries into the visible region through its boundary (gaps of a few invisible cells that
  /// the walk crosses on its own are not entries).
  std::int64_t Entries = 0;
  std::int64_t LostRays = 0;      ///< rays that lost the mesh and could not be recovered
  std::int64_t RecoveredRays = 0; ///< rays that lost the mesh and were recovered
  std::int64_t TerminatedRays = 0; ///< rays stopped by early ray termination
  std::int64_t StepLimitRays = 0; ///< rays stopped by the hard step bound
  bool SkippedEmptySpace = false; ///< RenderSettings::Skip was used (entries: visible region)
  double Seconds = 0.0;
};

/**
 * Everything a ray needs, precomputed once per mesh (one compact record per tetrahedron):
 * interpolation coefficients, face planes, the neighbour across each face, boundary faces for
 * entry, and,
 * only when asked for, the gradient interpolants used for shading.
 */
class PreparedMesh
{
public:
  PreparedMesh();
  ~PreparedMesh();
  PreparedMesh(const PreparedMesh&) = delete;
  PreparedMesh& operator=(const PreparedMesh&) = delete;

  /// Returns false and sets @a error for unusable input (no tetrahedra, ids out of range,
  /// non-finite points; more than 2^29 tetrahedra or point ids above 2^31 - 1) and when memory
  /// runs out (no exception leaves Build(), ActiveRegion::Build() or RenderImage()). Degenerate
  /// (numerically flat) cells are kept so that neighbours stay linked; the walk passes through
  /// them and they take their mean vertex value.
  /// @a keepVertices keeps the vertex positions and ids that an ActiveRegion (empty-space
  /// skipping) needs; without them the vertex lists are dropped after preprocessing.
  bool Build(const TetMeshInput& mesh, bool needGradients, bool smoothGradients,
    std::string& error, const ParallelFor& parallelFor = ParallelFor(), bool keepVertices = true);

  bool HasGradients() const;
  /// Built from TetMeshInput::CellScalars (constant per cell).
  bool HasCellScalars() const;
  bool HasSmoothGradients() const;
  /// Frees the gradient interpolants (e.g. when shading is turned off).
  void ReleaseGradients();
  /// True when the vertex lists were kept (Build's keepVertices); ReleaseVertices() frees them
  /// (an ActiveRegion built afterwards stays inactive).
  bool HasVertices() const;
  void ReleaseVertices();

  std::int64_t GetNumberOfTets() const;
  std::int64_t GetNumberOfBoundaryFaces() const;
  std::int64_t GetNumberOfDegenerateTets() const;
  /// Cell faces shared by cells that are not a conforming pair: folded or overlapping cells that
  /// lie on the same side of the face, or faces of more than two cells. Such meshes do not
  /// partition space; the walk treats these faces as boundary and checks after every exit
  /// whether the ray is still inside other cells (counted as recovered rays).
  std::int64_t GetNumberOfUnmatchedFaces() const;
  /// Finite scalar range of the mesh.
  void GetScalarRange(double range[2]) const;
  /// Axis-aligned bounds xmin,xmax,ymin,ymax,zmin,zmax.
  void GetBounds(double bounds[6]) const;
  /// Bytes held by the precomputed arrays.
  std::size_t GetMemoryBytes() const;

  struct Impl;
  const Impl* GetImpl() const { return this->Internal.get(); }

private:
  bool BuildUnguarded(const TetMeshInput& mesh, bool needGradients, bool smoothGradients,
    std::string& error, const ParallelFor& parallelFor, bool keepVertices);
  std::unique_ptr<Impl> Internal;
};

/**
 * Empty-space skipping for one mesh and one "what is visible" setting: a cell is invisible when
 * the opacity transfer function is zero over its whole scalar range or its gradient opacity
 * factor is zero (composite, shaded or not), or when no iso value lies in that range
 * (iso-surfaces), and always when it has no data. The
 * walk leaves the visible region where it meets an invisible cell and the ray re-enters through
 * a boundary hierarchy over the visible region's faces, so the invisible cells cost nothing.
 * This generalises the paper's entry (section 2.2) and its omitted empty cells (section 5) to a
 * region chosen per transfer function, without touching the mesh. Not used for maximum
 * intensity (every cell can hold the maximum) nor on meshes with flat cells.
 */
class ActiveRegion
{
public:
  ActiveRegion();
  ~ActiveRegion();
  ActiveRegion(const ActiveRegion&) = delete;
  ActiveRegion& operator=(const ActiveRegion&) = delete;

  /// Classifies the cells of @a mesh for @a tf and @a settings (Blend, IsoValues) and builds
  /// the visible region's boundary. Returns false and sets @a error for a bad transfer
  /// function; a setting that cannot be skipped gives an inactive region (IsActive() false).
  bool Build(const PreparedMesh& mesh, const TransferFunction& tf, const RenderSettings& settings,
    std::string& error);
  /// True when it was built for this mesh (the same PreparedMesh::Build()) and the same
  /// blend mode, opacity and gradient opacity functions and iso values.
  bool Matches(
    const PreparedMesh& mesh, const TransferFunction& tf, const RenderSettings& settings) const;
  /// Some cells are skipped (false also when nothing was built).
  bool IsActive() const;
  std::int64_t GetNumberOfVisibleTets() const;
  std::int64_t GetNumberOfBoundaryFaces() const;
  std::size_t GetMemoryBytes() const;

  struct Impl;
  const Impl* GetImpl() const { return this->Internal.get(); }

private:
  bool BuildUnguarded(const PreparedMesh& mesh, const TransferFunction& tf,
    const RenderSettings& settings, std::string& error);
  std::unique_ptr<Impl> Internal;
};

/**
 * Render @a mesh into @a rgba (Width*Height*4 floats, premultiplied colour, alpha = accumulated
 * opacity, rows bottom to top). Returns false and sets @a error for bad settings.
 */
bool RenderImage(const PreparedMesh& mesh, const TransferFunction& tf,
  const RenderSettings& settings, float* rgba, RenderStats& stats, std::string& error);

} // namespace tetracast

#endif
