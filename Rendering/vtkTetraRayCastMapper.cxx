// SPDX-License-Identifier: BSD-3-Clause
#include "vtkTetraRayCastMapper.h"

#include "TetraRayCaster.h"

#include "vtkAlgorithm.h"
#include "vtkArrayDispatch.h"
#include "vtkCamera.h"
#include "vtkCellArray.h"
#include "vtkCellData.h"
#include "vtkCellType.h"
#include "vtkColorTransferFunction.h"
#include "vtkContourValues.h"
#include "vtkDataArray.h"
#include "vtkDataArrayRange.h"
#include "vtkDataSetTriangleFilter.h"
#include "vtkFloatArray.h"
#include "vtkIdList.h"
#include "vtkIdTypeArray.h"
#include "vtkImageData.h"
#include "vtkLight.h"
#include "vtkLightCollection.h"
#include "vtkMath.h"
#include "vtkMatrix4x4.h"
#include "vtkNew.h"
#include "vtkObjectFactory.h"
#include "vtkOpenGLHelper.h"
#include "vtkOpenGLRenderUtilities.h"
#include "vtkOpenGLRenderWindow.h"
#include "vtkOpenGLShaderCache.h"
#include "vtkOpenGLState.h"
#include "vtkOpenGLVertexArrayObject.h"
#include "vtkShaderProgram.h"
#include "vtkTextureObject.h"
#include "vtkPiecewiseFunction.h"
#include "vtkPointData.h"
#include "vtkPoints.h"
#include "vtkRenderWindow.h"
#include "vtkRenderer.h"
#include "vtkSMPTools.h"
#include "vtkSmartPointer.h"
#include "vtkTetraCastSMPFor.h"
#include "vtkTimerLog.h"
#include "vtkUnsignedCharArray.h"
#include "vtkUnstructuredGrid.h"
#include "vtkUnstructuredGridBase.h"
#include "vtkVolume.h"
#include "vtkVolumeProperty.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <exception>
#include <limits>
#include <new>
#include <string>
#include <vector>

namespace
{
using tetracast_vtk::MakeSMPParallelFor;

// Copies any 1-component array (or the points' 3-component array) into doubles.
struct ToDoubleWorker
{
  template <typename ArrayT>
  void operator()(ArrayT* array, double* out)
  {
    const auto values = vtk::DataArrayValueRange(array);
    const vtkIdType n = static_cast<vtkIdType>(values.size());
    vtkSMPTools::For(0, n,
      [&](vtkIdType begin, vtkIdType end)
      {
        for (vtkIdType i = begin; i < end; ++i)
        {
          out[i] = static_cast<double>(values[i]);
        }
      });
  }
};

void CopyToDouble(vtkDataArray* array, std::vector<double>& out)
{
  out.resize(static_cast<std::size_t>(array->GetNumberOfValues()));
  ToDoubleWorker worker;
  if (!vtkArrayDispatch::Dispatch::Execute(array, worker, out.data()))
  {
    worker(array, out.data());
  }
}

// A VTK transfer function is linear between nodes only with midpoint 0.5, sharpness 0 and a
// linear scale in RGB space; elsewhere it is sampled finely enough that the piecewise-linear
// core reproduces it.
constexpr int kSubdivisions = 32;

bool IsLinearNode(double midpoint, double sharpness)
{
  return std::abs(midpoint - 0.5) < 1e-12 && std::abs(sharpness) < 1e-12;
}

void ConvertOpacity(vtkPiecewiseFunction* pwf, tetracast::TransferFunction& tf)
{
  tf.OpacityX.clear();
  tf.OpacityY.clear();
  const int n = pwf ? pwf->GetSize() : 0;
  for (int i = 0; i < n; ++i)
  {
    double node[4];
    pwf->GetNodeValue(i, node);
    tf.OpacityX.push_back(node[0]);
    tf.OpacityY.push_back(static_cast<float>(node[1]));
    if (i + 1 < n && !IsLinearNode(node[2], node[3]))
    {
      double next[4];
      pwf->GetNodeValue(i + 1, next);
      for (int k = 1; k < kSubdivisions; ++k)
      {
        const double x = node[0] + (next[0] - node[0]) * k / kSubdivisions;
        tf.OpacityX.push_back(x);
        tf.OpacityY.push_back(static_cast<float>(pwf->GetValue(x)));
      }
    }
  }
  tf.ClampOpacity = pwf ? pwf->GetClamping() != 0 : true;
}

void ConvertGray(vtkPiecewiseFunction* pwf, tetracast::TransferFunction& tf)
{
  tetracast::TransferFunction tmp;
  ConvertOpacity(pwf, tmp);
  tf.ColorX = tmp.OpacityX;
  tf.ColorRGB.clear();
  for (float g : tmp.OpacityY)
  {
    tf.ColorRGB.insert(tf.ColorRGB.end(), { g, g, g });
  }
  tf.ClampColor = tmp.ClampOpacity;
}

void ConvertColor(vtkColorTransferFunction* ctf, tetracast::TransferFunction& tf)
{
  tf.ColorX.clear();
  tf.ColorRGB.clear();
  const int n = ctf ? ctf->GetSize() : 0;
  const bool linearSpace =
    ctf && ctf->GetColorSpace() == VTK_CTF_RGB && ctf->GetScale() == VTK_CTF_LINEAR;
  for (int i = 0; i < n; ++i)
  {
    double node[6];
    ctf->GetNodeValue(i, node);
    tf.ColorX.push_back(node[0]);
    tf.ColorRGB.insert(tf.ColorRGB.end(),
      { static_cast<float>(node[1]), static_cast<float>(node[2]), static_cast<float>(node[3]) });
    if (i + 1 < n && (!linearSpace || !IsLinearNode(node[4], node[5])))
    {
      double next[6];
      ctf->GetNodeValue(i + 1, next);
      for (int k = 1; k < kSubdivisions; ++k)
      {
        const double x = node[0] + (next[0] - node[0]) * k / kSubdivisions;
        double rgb[3];
        ctf->GetColor(x, rgb);
        tf.ColorX.push_back(x);
        tf.ColorRGB.insert(tf.ColorRGB.end(),
          { static_cast<float>(rgb[0]), static_cast<float>(rgb[1]), static_cast<float>(rgb[2]) });
      }
    }
  }
  tf.ClampColor = ctf ? ctf->GetClamping() != 0 : true;
}

void CopyMatrix(vtkMatrix4x4* m, double out[16])
{
  for (int i = 0; i < 4; ++i)
  {
    for (int j = 0; j < 4; ++j)
    {
      out[4 * i + j] = m->GetElement(i, j);
    }
  }
}
} // namespace

namespace
{
// Everything a render needs besides the camera: transfer functions and render settings.
struct FrameSetup
{
  tetracast::TransferFunction TF;
  tetracast::RenderSettings Settings;
};
} // namespace

// Draws the ray-cast image into the renderer's viewport, texel k exactly on pixel k (VTK's
// vtkRayCastImageDisplayHelper maps texel centres to the viewport's edges, which resamples the
// image by up to half a pixel), blended with premultiplied alpha over what is already drawn.
struct ImageDrawer
{
  vtkNew<vtkTextureObject> Texture;
  vtkOpenGLHelper Quad;

  void Draw(vtkRenderer* ren, const int size[2], const unsigned char* rgba, float depth,
    bool linear)
  {
    auto* win = vtkOpenGLRenderWindow::SafeDownCast(ren->GetRenderWindow());
    if (!win)
    {
      return;
    }
    this->Texture->SetContext(win);
    const int filter = linear ? vtkTextureObject::Linear : vtkTextureObject::Nearest;
    this->Texture->SetMinificationFilter(filter);
    this->Texture->SetMagnificationFilter(filter);
    this->Texture->SetWrapS(vtkTextureObject::ClampToEdge);
    this->Texture->SetWrapT(vtkTextureObject::ClampToEdge);
    this->Texture->Create2DFromRaw(static_cast<unsigned int>(size[0]),
      static_cast<unsigned int>(size[1]), 4, VTK_UNSIGNED_CHAR,
      const_cast<unsigned char*>(rgba));
    static const char* vs = "//VTK::System::Dec\n"
                            "attribute vec4 vertexMC;\n"
                            "attribute vec2 tcoordMC;\n"
                            "varying vec2 tcoordVC;\n"
                            "void main() { tcoordVC = tcoordMC; gl_Position = vertexMC; }\n";
    static const char* fs = "//VTK::System::Dec\n"
                            "//VTK::Output::Dec\n"
                            "varying vec2 tcoordVC;\n"
                            "uniform sampler2D source;\n"
                            "void main() { gl_FragData[0] = texture2D(source, tcoordVC); }\n";
    vtkShaderProgram* program = win->GetShaderCache()->ReadyShaderProgram(vs, fs, "");
    if (!program)
    {
      return;
    }
    if (program != this->Quad.Program)
    {
      this->Quad.Program = program;
      this->Quad.VAO->ShaderProgramChanged();
    }
    vtkOpenGLState* state = win->GetState();
    vtkOpenGLState::ScopedglDepthMask depthMask(state);
    vtkOpenGLState::ScopedglBlendFuncSeparate blendFunc(state);
    vtkOpenGLState::ScopedglEnableDisable blend(state, GL_BLEND);
    state->vtkglDepthMask(GL_FALSE);
    state->vtkglEnable(GL_BLEND);
    state->vtkglBlendFuncSeparate(GL_ONE, GL_ONE_MINUS_SRC_ALPHA, GL_ONE, GL_ONE_MINUS_SRC_ALPHA);
    this->Texture->Activate();
    program->SetUniformi("source", this->Texture->GetTextureUnit());
    float verts[12] = { -1.f, -1.f, depth, 1.f, -1.f, depth, 1.f, 1.f, depth, -1.f, 1.f, depth };
    float tcoords[8] = { 0.f, 0.f, 1.f, 0.f, 1.f, 1.f, 0.f, 1.f };
    vtkOpenGLRenderUtilities::RenderQuad(verts, tcoords, program, this->Quad.VAO);
    this->Texture->Deactivate();
  }

  void Release(vtkWindow* win)
  {
    this->Texture->ReleaseGraphicsResources(win);
    this->Quad.ReleaseGraphicsResources(win);
  }
};

struct vtkTetraRayCastMapper::Internals
{
  ImageDrawer Drawer;

  tetracast::PreparedMesh Mesh;
  tetracast::ActiveRegion Region; ///< empty-space skipping for the current transfer function
  bool Valid = false;
  vtkMTimeType InputTime = 0;
  vtkDataArray* ScalarArray = nullptr;
  vtkMTimeType ScalarTime = 0;
  vtkDataSet* Input = nullptr;
  bool BuiltSmooth = false;
  bool BuiltCellData = false;
  std::string Error;

  std::vector<float> Rgba;
  std::vector<unsigned char> Texture;
  std::vector<float> Depth;

  vtkDataSet* CheckedInput = nullptr;
  vtkMTimeType CheckedTime = 0;     // the input's MTime (any change) at the last check
  vtkMTimeType CheckedGeometry = 0; // the MTime of its points and cells at the last check
  vtkSmartPointer<vtkDataSet> Tetrahedralized; // only for inputs with non-tetrahedral cells
  /// For each point / tetrahedron of Tetrahedralized the input point / cell it comes from
  /// (empty when the tetrahedralization made new points: its attributes are then its own).
  /// With them the tetrahedralization depends on the geometry only, not on the scalars.
  std::vector<vtkIdType> TetPointIds, TetCellIds;
  /// A 2-D transfer function was warned about (see SetupFrame).
  bool WarnedUnsupportedTF = false;
  /// Gradient opacity on cell scalars (no gradient inside a cell) was warned about.
  bool WarnedCellGradientOpacity = false;

  bool PrepareMesh(vtkDataSet* input, vtkDataArray* scalars, bool cellData, bool needGradients,
    bool smooth, bool needVertices, double& seconds, vtkDataSet* tetInput);
  /// SetupFrameUnguarded with an exception (std::bad_alloc while the mesh is converted and
  /// preprocessed) reported as an error: escaping into VTK or Python it ends the process.
  bool SetupFrame(vtkTetraRayCastMapper* self, vtkVolume* vol, FrameSetup& frame,
    std::string& error)
  {
    try
    {
      return this->SetupFrameUnguarded(self, vol, frame, error);
    }
    catch (const std::bad_alloc&)
    {
      error = "out of memory while preparing the mesh";
    }
    catch (const std::exception& e)
    {
      error = e.what();
    }
    // Everything that may be half made is checked and built again on the next frame (a
    // tetrahedralization cut short would otherwise pass for done).
    this->Valid = false;
    this->CheckedInput = nullptr;
    this->Tetrahedralized = nullptr;
    this->TetPointIds.clear();
    this->TetCellIds.clear();
    return false;
  }
  bool SetupFrameUnguarded(vtkTetraRayCastMapper* self, vtkVolume* vol, FrameSetup& frame,
    std::string& error);
  static void StoreStats(vtkTetraRayCastMapper* self, const tetracast::RenderStats& st);
};

namespace
{
/// Sizes a frame buffer; false, with an error, when memory runs out (never an exception into
/// the render window's caller).
template <class T>
bool SizeBuffer(vtkTetraRayCastMapper* self, std::vector<T>& buffer, std::size_t n)
{
  try
  {
    buffer.resize(n);
    return true;
  }
  catch (const std::bad_alloc&)
  {
    vtkErrorWithObjectMacro(self, "Cannot render: out of memory for a frame buffer of " << n
                                                                               << " values.");
    return false;
  }
}
} // namespace

// Here is the VTK class proper.
vtkStandardNewMacro(vtkTetraRayCastMapper);

//------------------------------------------------------------------------------
vtkTetraRayCastMapper::vtkTetraRayCastMapper()
  : Internal(new Internals)
{
}

//------------------------------------------------------------------------------
vtkTetraRayCastMapper::~vtkTetraRayCastMapper() = default;

//------------------------------------------------------------------------------
vtkIdType vtkTetraRayCastMapper::GetNumberOfTetrahedra()
{
  return this->Internal->Valid ? static_cast<vtkIdType>(this->Internal->Mesh.GetNumberOfTets())
                               : 0;
}

//------------------------------------------------------------------------------
vtkIdType vtkTetraRayCastMapper::GetNumberOfUnmatchedFaces()
{
  return this->Internal->Valid
    ? static_cast<vtkIdType>(this->Internal->Mesh.GetNumberOfUnmatchedFaces())
    : 0;
}

//------------------------------------------------------------------------------
void vtkTetraRayCastMapper::ReleaseGraphicsResources(vtkWindow* win)
{
  this->Internal->Drawer.Release(win);
}

namespace
{
// Fills the core's raw mesh from any vtkUnstructuredGridBase made of tetrahedra.
bool ExtractTetrahedra(vtkDataSet* input, std::vector<double>& points,
  std::vector<std::int64_t>& tets, std::string& error)
{
  vtkPoints* pts = nullptr;
  if (auto* ug = vtkUnstructuredGridBase::SafeDownCast(input))
  {
    pts = ug->GetPoints();
  }
  if (!pts || input->GetNumberOfPoints() == 0)
  {
    error = "the input has no points";
    return false;
  }
  CopyToDouble(pts->GetData(), points);
  const vtkIdType nCells = input->GetNumberOfCells();
  tets.resize(static_cast<std::size_t>(4 * nCells));
  if (auto* grid = vtkUnstructuredGrid::SafeDownCast(input))
  {
    vtkCellArray* cells = grid->GetCells();
    vtkNew<vtkIdList> ids;
    for (vtkIdType c = 0; c < nCells; ++c)
    {
      cells->GetCellAtId(c, ids);
      for (int k = 0; k < 4; ++k)
      {
        tets[4 * c + k] = ids->GetId(k);
      }
    }
  }
  else
  {
    vtkNew<vtkIdList> ids;
    for (vtkIdType c = 0; c < nCells; ++c)
    {
      input->GetCellPoints(c, ids);
      for (int k = 0; k < 4; ++k)
      {
        tets[4 * c + k] = ids->GetId(k);
      }
    }
  }
  return true;
}

/// The modification time of the input's points and cells (its attributes excluded), or of the
/// whole input when it is not a vtkUnstructuredGrid.
vtkMTimeType GeometryTime(vtkDataSet* input)
{
  auto* grid = vtkUnstructuredGrid::SafeDownCast(input);
  if (!grid || !grid->GetPoints() || !grid->GetCells())
  {
    return input->GetMTime();
  }
  vtkMTimeType t = std::max(grid->GetPoints()->GetMTime(), grid->GetCells()->GetMTime());
  if (vtkUnsignedCharArray* types = grid->GetCellTypesArray())
  {
    t = std::max(t, types->GetMTime());
  }
  return t;
}

/// Tetrahedralizes the structure of @a input (vtkDataSetTriangleFilter) with the ids of the
/// input point and cell of each output point and tetrahedron, which @a pointIds and @a cellIds
/// receive; both stay empty when the filter made new points (their attributes are then those of
/// a tetrahedralization of the whole input, in @a out). False when no tetrahedron results.
bool Tetrahedralize(vtkDataSet* input, vtkSmartPointer<vtkDataSet>& out,
  std::vector<vtkIdType>& pointIds, std::vector<vtkIdType>& cellIds)
{
  vtkSmartPointer<vtkDataSet> shell = vtk::TakeSmartPointer(input->NewInstance());
  shell->CopyStructure(input);
  const char* idName = "vtkTetraRayCastMapperIds";
  for (int which = 0; which < 2; ++which)
  {
    const vtkIdType n = which == 0 ? input->GetNumberOfPoints() : input->GetNumberOfCells();
    vtkNew<vtkIdTypeArray> ids;
    ids->SetName(idName);
    ids->SetNumberOfTuples(n);
    if (ids->GetNumberOfTuples() != n)
    {
      throw std::bad_alloc(); // reported by SetupFrame
    }
    for (vtkIdType i = 0; i < n; ++i)
    {
      ids->SetValue(i, i);
    }
    if (which == 0)
    {
      shell->GetPointData()->AddArray(ids);
    }
    else
    {
      shell->GetCellData()->AddArray(ids);
    }
  }
  vtkNew<vtkDataSetTriangleFilter> tetra;
  tetra->SetInputData(shell);
  tetra->TetrahedraOnlyOn();
  tetra->Update();
  vtkDataSet* result = tetra->GetOutput();
  if (result->GetNumberOfCells() == 0)
  {
    return false;
  }
  auto* pids = vtkIdTypeArray::SafeDownCast(result->GetPointData()->GetArray(idName));
  auto* cids = vtkIdTypeArray::SafeDownCast(result->GetCellData()->GetArray(idName));
  if (result->GetNumberOfPoints() == input->GetNumberOfPoints() && pids && cids &&
    pids->GetNumberOfTuples() == result->GetNumberOfPoints() &&
    cids->GetNumberOfTuples() == result->GetNumberOfCells())
  {
    pointIds.assign(pids->GetPointer(0), pids->GetPointer(0) + pids->GetNumberOfTuples());
    cellIds.assign(cids->GetPointer(0), cids->GetPointer(0) + cids->GetNumberOfTuples());
    out = result;
    return true;
  }
  // New points (interpolated ids mean nothing): the whole input, attributes included.
  tetra->SetInputData(input);
  tetra->Update();
  out = tetra->GetOutput();
  return out->GetNumberOfCells() > 0;
}

bool AllTetrahedra(vtkDataSet* input)
{
  if (auto* grid = vtkUnstructuredGrid::SafeDownCast(input))
  {
    if (grid->IsHomogeneous())
    {
      return grid->GetNumberOfCells() == 0 || grid->GetCellType(0) == VTK_TETRA;
    }
    return false;
  }
  for (vtkIdType c = 0; c < input->GetNumberOfCells(); ++c)
  {
    if (input->GetCellType(c) != VTK_TETRA)
    {
      return false;
    }
  }
  return true;
}
} // namespace

//------------------------------------------------------------------------------
// Brings the preprocessed mesh up to date: rebuilt only when the input, the scalars or the
// need for gradients changed (gradients are freed when no longer needed).
bool vtkTetraRayCastMapper::Internals::PrepareMesh(vtkDataSet* input, vtkDataArray* scalars,
  bool cellData, bool needGradients, bool smooth, bool needVertices, double& seconds,
  vtkDataSet* tetInput)
{
  Internals& in = *this;
  seconds = 0.0;
  const bool gradientsOk =
    !needGradients || (in.Mesh.HasGradients() && in.BuiltSmooth == smooth);
  const bool verticesOk = !needVertices || in.Mesh.HasVertices();
  if (in.Valid && in.Input == input && in.InputTime == input->GetMTime() &&
    in.ScalarArray == scalars && in.ScalarTime == scalars->GetMTime() &&
    in.BuiltCellData == cellData && gradientsOk && verticesOk)
  {
    // Only what the current rendering needs stays: gradients for shading and iso-surfaces,
    // vertex lists for empty-space skipping.
    if (!needGradients && in.Mesh.HasGradients())
    {
      in.Mesh.ReleaseGradients();
    }
    if (!needVertices && in.Mesh.HasVertices())
    {
      in.Mesh.ReleaseVertices();
    }
    return true;
  }
  vtkNew<vtkTimerLog> timer;
  timer->StartTimer();
  in.Valid = false;

  std::vector<double> points;
  std::vector<std::int64_t> tets;
  std::vector<double> values;
  vtkDataSet* source = tetInput ? tetInput : input;
  vtkDataArray* sourceScalars = scalars;
  const bool mapped = tetInput && !in.TetPointIds.empty();
  if (tetInput && !mapped)
  {
    // The same array of the tetrahedralized copy: by position (vtkDataSetTriangleFilter keeps
    // the point arrays in order, and gives every tetrahedron its cell's cell data; unnamed
    // arrays have nothing else), else by name.
    vtkDataSetAttributes* ipd = cellData
      ? static_cast<vtkDataSetAttributes*>(input->GetCellData())
      : static_cast<vtkDataSetAttributes*>(input->GetPointData());
    vtkDataSetAttributes* tpd = cellData
      ? static_cast<vtkDataSetAttributes*>(tetInput->GetCellData())
      : static_cast<vtkDataSetAttributes*>(tetInput->GetPointData());
    sourceScalars = nullptr;
    int index = -1;
    for (int a = 0; a < ipd->GetNumberOfArrays(); ++a)
    {
      if (ipd->GetAbstractArray(a) == scalars)
      {
        index = a;
      }
    }
    if (index >= 0 && tpd->GetNumberOfArrays() == ipd->GetNumberOfArrays())
    {
      vtkDataArray* candidate = tpd->GetArray(index);
      const char* a = candidate ? candidate->GetName() : nullptr;
      const char* b = scalars->GetName();
      if (candidate && ((!a && !b) || (a && b && std::strcmp(a, b) == 0)))
      {
        sourceScalars = candidate;
      }
    }
    if (!sourceScalars && scalars->GetName())
    {
      sourceScalars = tpd->GetArray(scalars->GetName());
    }
    if (!sourceScalars)
    {
      in.Error = "the tetrahedralized input lost its scalars";
      return false;
    }
  }
  if (!ExtractTetrahedra(source, points, tets, in.Error))
  {
    return false;
  }
  CopyToDouble(sourceScalars, values);
  if (mapped)
  {
    // The input's values through the tetrahedralization's point / cell ids.
    const vtkIdType n = static_cast<vtkIdType>(values.size());
    const vtkIdType want = cellData ? input->GetNumberOfCells() : input->GetNumberOfPoints();
    if (n != want)
    {
      in.Error = "the scalars have " + std::to_string(n) + " values for " +
        std::to_string(want) + (cellData ? " cells" : " points");
      return false;
    }
    const std::vector<vtkIdType>& ids = cellData ? in.TetCellIds : in.TetPointIds;
    std::vector<double> mappedValues(ids.size(), std::numeric_limits<double>::quiet_NaN());
    for (std::size_t i = 0; i < ids.size(); ++i)
    {
      if (ids[i] >= 0 && ids[i] < n)
      {
        mappedValues[i] = values[static_cast<std::size_t>(ids[i])];
      }
    }
    values.swap(mappedValues);
  }
  const std::size_t expected = cellData ? tets.size() / 4 : points.size() / 3;
  if (values.size() != expected)
  {
    in.Error = "the scalars have " + std::to_string(values.size()) + " values for " +
      std::to_string(expected) + (cellData ? " cells" : " points");
    return false;
  }

  tetracast::TetMeshInput raw;
  raw.NumberOfPoints = static_cast<std::int64_t>(points.size() / 3);
  raw.Points = points.data();
  raw.NumberOfTets = static_cast<std::int64_t>(tets.size() / 4);
  raw.Tets = tets.data();
  if (cellData)
  {
    raw.CellScalars = values.data();
  }
  else
  {
    raw.Scalars = values.data();
  }
  if (!in.Mesh.Build(raw, needGradients, smooth, in.Error, MakeSMPParallelFor(), needVertices))
  {
    return false;
  }
  in.Valid = true;
  in.Input = input;
  in.InputTime = input->GetMTime();
  in.ScalarArray = scalars;
  in.ScalarTime = scalars->GetMTime();
  in.BuiltSmooth = smooth;
  in.BuiltCellData = cellData;
  timer->StopTimer();
  seconds = timer->GetElapsedTime();
  return true;
}

//------------------------------------------------------------------------------
// Shared by Render() and RenderToImage(): validates the input, prepares the mesh and fills
// transfer function and render settings (all but the camera and image size).
bool vtkTetraRayCastMapper::Internals::SetupFrameUnguarded(
  vtkTetraRayCastMapper* self, vtkVolume* vol, FrameSetup& frame, std::string& error)
{
  Internals& in = *this;
  vtkDataSet* input = self->GetDataSetInput();
  if (!input)
  {
    error = "no input";
    return false;
  }
  if (input->GetNumberOfCells() == 0 || input->GetNumberOfPoints() == 0)
  {
    error = "the input grid is empty";
    return false;
  }
  vtkVolumeProperty* prop = vol ? vol->GetProperty() : nullptr;
  if (!prop)
  {
    error = "the volume has no vtkVolumeProperty";
    return false;
  }

  int cellFlag = 0;
  vtkDataArray* scalars = vtkAbstractMapper::GetScalars(input, self->GetScalarMode(),
    self->GetArrayAccessMode(), self->GetArrayId(), self->GetArrayName(), cellFlag);
  if (!scalars)
  {
    error = "the input has no scalars to render (see SetScalarMode / SelectScalarArray)";
    return false;
  }
  if (scalars->GetNumberOfComponents() != 1)
  {
    error = "the scalars have " + std::to_string(scalars->GetNumberOfComponents()) +
      " components; one is needed";
    return false;
  }
  // Point data, cell data, or field data (cellFlag 2) that is one or the other by its count.
  bool cellData = cellFlag == 1;
  if (cellFlag == 2)
  {
    const vtkIdType n = scalars->GetNumberOfTuples();
    if (n == input->GetNumberOfPoints())
    {
      cellData = false;
    }
    else if (n == input->GetNumberOfCells())
    {
      cellData = true;
    }
    else
    {
      error = "the field-data scalars have " + std::to_string(n) +
        " values: neither one per point (" + std::to_string(input->GetNumberOfPoints()) +
        ") nor one per cell (" + std::to_string(input->GetNumberOfCells()) + ")";
      return false;
    }
  }

  // Cells are checked (and tetrahedralized if need be) once per change of the geometry: the
  // tetrahedralization keeps the input point and cell of each of its points and tetrahedra, so
  // new scalars (a time step) are mapped through them. When it made new points, whose values
  // it interpolates, it is redone on any change of the input.
  const vtkMTimeType geometryTime = GeometryTime(input);
  const bool mappedTets = in.Tetrahedralized && !in.TetPointIds.empty();
  if (in.CheckedInput != input || in.CheckedGeometry != geometryTime ||
    (!mappedTets && in.CheckedTime != input->GetMTime()))
  {
    in.CheckedInput = input;
    in.CheckedTime = input->GetMTime();
    in.CheckedGeometry = geometryTime;
    in.Tetrahedralized = nullptr;
    in.TetPointIds.clear();
    in.TetCellIds.clear();
    if (!AllTetrahedra(input))
    {
      vtkWarningWithObjectMacro(self, "The input has non-tetrahedral cells; tetrahedralizing "
                                      "it with vtkDataSetTriangleFilter.");
      if (!Tetrahedralize(input, in.Tetrahedralized, in.TetPointIds, in.TetCellIds))
      {
        in.CheckedInput = nullptr;
        error = "the input has no 3-D cells to render";
        return false;
      }
    }
  }

  const int blend = self->GetBlendMode();
  const bool iso = blend == vtkTetraRayCastMapper::ISOSURFACE_BLEND;
  if (cellFlag == 2 && in.Tetrahedralized && in.TetPointIds.empty())
  {
    error = "field-data scalars of a grid with non-tetrahedral cells are not supported (the "
            "tetrahedralized copy does not carry them); move them to the point or cell data";
    return false;
  }
  if (cellData && iso)
  {
    error = "iso-surfaces need point scalars; the selected scalars are cell data (convert them "
            "with vtkCellDataToPointData)";
    return false;
  }
  const bool shade = prop->GetShade(0) != 0;
  const bool needGradients = iso || shade;
  // Empty-space skipping needs the vertex lists (for the visible region's boundary); maximum
  // intensity projection never skips.
  const bool needVertices =
    self->SkipEmptySpace && blend != vtkTetraRayCastMapper::MAXIMUM_INTENSITY_BLEND;
  double prepSeconds = 0.0;
  if (!in.PrepareMesh(input, scalars, cellData, needGradients, self->SmoothGradients,
        needVertices,
        prepSeconds, in.Tetrahedralized))
  {
    error = in.Error;
    return false;
  }
  if (prepSeconds > 0.0)
  {
    self->PreprocessingTime = prepSeconds;
    const std::int64_t unmatched = in.Mesh.GetNumberOfUnmatchedFaces();
    if (unmatched > 0)
    {
      vtkWarningWithObjectMacro(self,
        "The mesh has " << unmatched
                        << " faces shared by cells that are not a conforming pair (folded or "
                           "overlapping cells, or more than two cells at a face): it does not "
                           "partition space, and the image is defined only where cells do not "
                           "overlap. Rays are checked after every exit (GetNumberOfUnmatchedFaces, "
                           "GetNumberOfRecoveredRays).");
    }
  }

  // 2-D transfer functions are not applied (as by VTK's unstructured mappers): said once while
  // one is set, so the image is not silently different from an image mapper's.
  const bool unsupported = prop->GetTransferFunctionMode() == vtkVolumeProperty::TF_2D;
  if (unsupported && !in.WarnedUnsupportedTF)
  {
    vtkWarningWithObjectMacro(self,
      "The volume property's 2-D transfer function is not applied: this mapper renders the "
      "scalar opacity, gradient opacity and colour transfer functions.");
  }
  in.WarnedUnsupportedTF = unsupported;

  tetracast::TransferFunction& tf = frame.TF;
  if (prop->GetColorChannels(0) == 1)
  {
    ConvertGray(prop->GetGrayTransferFunction(0), tf);
  }
  else
  {
    ConvertColor(prop->GetRGBTransferFunction(0), tf);
  }
  ConvertOpacity(prop->GetScalarOpacity(0), tf);
  tf.UnitDistance = std::max(prop->GetScalarOpacityUnitDistance(0), 1e-30);
  // Gradient opacity with the image mappers' convention: the function of the gradient
  // magnitude times GradientOpacitySpacing (their mean voxel spacing), clamped at a quarter of
  // the scalar range (their table's range).
  tf.GradientOpacityX.clear();
  tf.GradientOpacityY.clear();
  if (prop->HasGradientOpacity(0) && !prop->GetDisableGradientOpacity(0))
  {
    tetracast::TransferFunction go;
    ConvertOpacity(prop->GetStoredGradientOpacity(0), go);
    tf.GradientOpacityX = std::move(go.OpacityX);
    tf.GradientOpacityY = std::move(go.OpacityY);
    tf.ClampGradientOpacity = go.ClampOpacity;
    tf.GradientOpacityScale = self->GetGradientOpacitySpacing();
    double range[2];
    self->GetGradientOpacityScalarRange(range);
    auto width = [&range] { return range[1] - range[0]; }; // NaN and inf fail "> 0" below
    if (!(width() > 0.0 && std::isfinite(width())))
    {
      in.Mesh.GetScalarRange(range);
    }
    tf.GradientOpacityMaxMagnitude = width() > 0.0 && std::isfinite(width())
      ? 0.25 * width()
      : std::numeric_limits<double>::infinity();
  }
  const bool cellGradientOpacity = cellData &&
    std::any_of(tf.GradientOpacityY.begin(), tf.GradientOpacityY.end(),
      [](float y) { return y != 1.0f; });
  if (cellGradientOpacity && !in.WarnedCellGradientOpacity)
  {
    vtkWarningWithObjectMacro(self,
      "Gradient opacity on cell scalars: a cell's value is constant, its gradient zero, so "
      "every cell takes the gradient opacity function's value at 0.");
  }
  in.WarnedCellGradientOpacity = cellGradientOpacity;
  tf.Convention = self->GetOpacityConvention() == vtkTetraRayCastMapper::LINEAR
    ? tetracast::OpacityConvention::Linear
    : tetracast::OpacityConvention::Exponential;

  tetracast::RenderSettings& s = frame.Settings;
  switch (blend)
  {
    case vtkTetraRayCastMapper::MAXIMUM_INTENSITY_BLEND:
      s.Blend = tetracast::BlendMode::MaximumIntensity;
      break;
    case vtkTetraRayCastMapper::ISOSURFACE_BLEND:
      s.Blend = tetracast::BlendMode::IsoSurface;
      break;
    case vtkTetraRayCastMapper::COMPOSITE_BLEND:
      s.Blend = tetracast::BlendMode::Composite;
      break;
    default:
      error = "unsupported blend mode " + std::to_string(blend) +
        " (composite, maximum intensity or iso-surface)";
      return false;
  }
  s.Integration = static_cast<tetracast::IntegrationMode>(self->GetIntegrationMode());
  s.EarlyRayTerminationThreshold = self->GetEarlyRayTerminationThreshold();
  s.ImageRefinementTolerance = self->GetImageRefinementTolerance();
  if (iso)
  {
    vtkContourValues* values = prop->GetIsoSurfaceValues();
    const int n = values ? values->GetNumberOfContours() : 0;
    for (int k = 0; k < n; ++k)
    {
      const double v = values->GetValue(k);
      s.IsoValues.push_back(v);
      vtkPiecewiseFunction* pwf = prop->GetScalarOpacity(0);
      s.IsoOpacities.push_back(pwf ? std::min(1.0, std::max(0.0, pwf->GetValue(v))) : 1.0);
    }
  }
  s.Shade.Enabled = shade;
  s.Shade.Ambient = prop->GetAmbient(0);
  s.Shade.Diffuse = prop->GetDiffuse(0);
  s.Shade.Specular = prop->GetSpecular(0);
  s.Shade.SpecularPower = prop->GetSpecularPower(0);
  s.For = MakeSMPParallelFor();
  // A vtkVolume's scale (or shear): optical depth (ScalarOpacityUnitDistance) and the angles
  // of shading are measured in world coordinates, as by VTK's other mappers.
  vtkMatrix4x4* vm = vol->GetMatrix();
  for (int r = 0; r < 3; ++r)
  {
    for (int c = 0; c < 3; ++c)
    {
      s.MeshToWorld[3 * r + c] = vm->GetElement(r, c);
    }
  }
  // Clipping planes (vtkAbstractMapper::AddClippingPlane) in the data's coordinates: the side a
  // plane's normal points to is kept, as by VTK's other mappers. Each ray is cut exactly.
  s.ClipPlanes.clear();
  for (int i = 0; i < self->GetNumberOfClippingPlanes(); ++i)
  {
    double eq[4];
    self->GetClippingPlaneInDataCoords(vm, i, eq);
    s.ClipPlanes.insert(s.ClipPlanes.end(), eq, eq + 4);
  }

  // Empty-space skipping: the visible region is rebuilt when the mesh, the blend mode, the
  // opacity function, the gradient opacity or the iso values changed.
  s.Skip = nullptr;
  self->NumberOfVisibleTetrahedra = in.Mesh.GetNumberOfTets();
  if (self->SkipEmptySpace)
  {
    if (!in.Region.Matches(in.Mesh, tf, s))
    {
      vtkNew<vtkTimerLog> timer;
      timer->StartTimer();
      if (!in.Region.Build(in.Mesh, tf, s, error))
      {
        return false;
      }
      timer->StopTimer();
      self->PreprocessingTime = prepSeconds + timer->GetElapsedTime();
    }
    s.Skip = &in.Region;
    if (in.Region.IsActive())
    {
      self->NumberOfVisibleTetrahedra = in.Region.GetNumberOfVisibleTets();
    }
  }
  self->PreprocessedMemory =
    static_cast<vtkIdType>(in.Mesh.GetMemoryBytes() + (s.Skip ? in.Region.GetMemoryBytes() : 0));
  return true;
}

//------------------------------------------------------------------------------
// Data -> NDC matrix of @a camera for @a aspect, inverted: the core's ray generator.
static bool InverseViewProjection(vtkCamera* camera, vtkVolume* vol, double aspect,
  double out[16])
{
  vtkNew<vtkMatrix4x4> m;
  vtkMatrix4x4::Multiply4x4(
    camera->GetCompositeProjectionTransformMatrix(aspect, -1.0, 1.0), vol->GetMatrix(), m);
  vtkNew<vtkMatrix4x4> inv;
  vtkMatrix4x4::Invert(m, inv);
  CopyMatrix(inv, out);
  for (int i = 0; i < 16; ++i)
  {
    if (!std::isfinite(out[i]))
    {
      return false;
    }
  }
  return true;
}

//------------------------------------------------------------------------------
void vtkTetraRayCastMapper::Internals::StoreStats(
  vtkTetraRayCastMapper* self, const tetracast::RenderStats& st)
{
  self->NumberOfRays = st.Rays;
  self->NumberOfRaysHit = st.RaysHit;
  self->NumberOfCellSteps = st.CellSteps;
  self->NumberOfEntries = st.Entries;
  self->NumberOfTerminatedRays = st.TerminatedRays;
  self->NumberOfRecoveredRays = st.RecoveredRays;
  self->NumberOfLostRays = st.LostRays;
  self->NumberOfStepLimitRays = st.StepLimitRays;
  self->NumberOfInterpolatedPixels = st.InterpolatedPixels;
  self->LastRenderSkippedEmptySpace = st.SkippedEmptySpace;
}

//------------------------------------------------------------------------------
bool vtkTetraRayCastMapper::RenderToImage(
  vtkCamera* camera, vtkVolume* volume, int width, int height, vtkImageData* output)
{
  if (!camera || !volume || !output)
  {
    vtkErrorMacro("RenderToImage needs a camera, a volume and an output image.");
    return false;
  }
  if (width <= 0 || height <= 0 || width > 32768 || height > 32768)
  {
    vtkErrorMacro("RenderToImage: invalid image size " << width << " x " << height << ".");
    return false;
  }
  if (this->GetInputAlgorithm())
  {
    this->GetInputAlgorithm()->Update();
  }
  vtkNew<vtkTimerLog> timer;
  timer->StartTimer();
  FrameSetup frame;
  std::string error;
  if (!this->Internal->SetupFrame(this, volume, frame, error))
  {
    vtkErrorMacro("Cannot render: " << error << ".");
    return false;
  }
  tetracast::RenderSettings& s = frame.Settings;
  s.Width = width;
  s.Height = height;
  if (!InverseViewProjection(camera, volume, static_cast<double>(width) / height,
        s.InverseViewProjection))
  {
    vtkErrorMacro("Cannot render: the camera matrix is singular.");
    return false;
  }

  output->SetDimensions(width, height, 1);
  output->SetOrigin(0, 0, 0);
  output->SetSpacing(1, 1, 1);
  vtkNew<vtkFloatArray> rgba;
  rgba->SetName("RGBA");
  rgba->SetNumberOfComponents(4);
  if (!rgba->SetNumberOfValues(4 * static_cast<vtkIdType>(width) * height))
  {
    vtkErrorMacro("Cannot render: out of memory for a " << width << " x " << height
                                                        << " RGBA image.");
    return false;
  }
  tetracast::RenderStats stats;
  if (!tetracast::RenderImage(this->Internal->Mesh, frame.TF, s, rgba->GetPointer(0), stats,
        error))
  {
    vtkErrorMacro("Cannot render: " << error << ".");
    return false;
  }
  output->GetPointData()->SetScalars(rgba);
  Internals::StoreStats(this, stats);
  timer->StopTimer();
  this->TimeToDraw = timer->GetElapsedTime();
  return true;
}

//------------------------------------------------------------------------------
void vtkTetraRayCastMapper::Render(vtkRenderer* ren, vtkVolume* vol)
{
  if (!ren || !vol || !ren->GetRenderWindow())
  {
    return;
  }
  if (this->GetInputAlgorithm())
  {
    this->GetInputAlgorithm()->UpdateInformation();
    this->GetInputAlgorithm()->Update();
  }
  vtkNew<vtkTimerLog> timer;
  timer->StartTimer();

  FrameSetup frame;
  std::string error;
  if (!this->Internal->SetupFrame(this, vol, frame, error))
  {
    vtkErrorMacro("Cannot render: " << error << ".");
    return;
  }

  int tiled[2];
  ren->GetTiledSize(&tiled[0], &tiled[1]);
  const double dist = this->ImageSampleDistance;
  int viewport[2] = { std::max(1, static_cast<int>(tiled[0] / dist)),
    std::max(1, static_cast<int>(tiled[1] / dist)) };
  tetracast::RenderSettings& s = frame.Settings;
  s.Width = viewport[0];
  s.Height = viewport[1];
  this->LastRenderWasInteractive =
    ren->GetRenderWindow()->GetDesiredUpdateRate() >= this->InteractiveUpdateRate;
  if (this->LastRenderWasInteractive)
  {
    s.ImageRefinementTolerance =
      std::max(s.ImageRefinementTolerance, this->InteractiveImageRefinementTolerance);
  }
  // The aspect the renderer's camera uses for the geometry (vtkRenderer::GetAspect can be stale
  // until the window size changes).
  const double aspectRatio = ren->GetTiledAspectRatio();
  if (!InverseViewProjection(
        ren->GetActiveCamera(), vol, aspectRatio, s.InverseViewProjection))
  {
    vtkErrorMacro("Cannot render: the camera matrix is singular.");
    return;
  }

  // Lights: directional approximations of the renderer's lights, in world coordinates
  // (RenderSettings::MeshToWorld carries the volume's matrix).
  vtkLightCollection* lights = ren->GetLights();
  vtkCollectionSimpleIterator it;
  lights->InitTraversal(it);
  while (vtkLight* light = lights->GetNextLight(it))
  {
    if (!light->GetSwitch() || light->GetIntensity() <= 0.0)
    {
      continue;
    }
    double* p = light->GetTransformedPosition();
    double* f = light->GetTransformedFocalPoint();
    double dir[3] = { p[0] - f[0], p[1] - f[1], p[2] - f[2] };
    if (vtkMath::Normalize(dir) <= 0.0)
    {
      continue;
    }
    tetracast::Light l;
    const double* c = light->GetDiffuseColor();
    for (int a = 0; a < 3; ++a)
    {
      l.Direction[a] = dir[a];
      l.Color[a] = c[a] * light->GetIntensity();
    }
    s.Shade.Lights.push_back(l);
  }

  // Depth of opaque geometry already drawn.
  Internals& in = *this->Internal;
  s.Depth = nullptr;
  if (this->IntermixIntersectingGeometry && ren->GetNumberOfPropsRendered() > 0)
  {
    const double* vp = ren->GetViewport();
    const int* winSize = ren->GetRenderWindow()->GetSize();
    const int x1 = static_cast<int>(vp[0] * winSize[0]);
    const int y1 = static_cast<int>(vp[1] * winSize[1]);
    std::vector<float> z;
    if (!SizeBuffer(this, z, static_cast<std::size_t>(tiled[0]) * tiled[1]))
    {
      return;
    }
    if (ren->GetRenderWindow()->GetZbufferData(
          x1, y1, x1 + tiled[0] - 1, y1 + tiled[1] - 1, z.data()) == VTK_OK)
    {
      if (!SizeBuffer(this, in.Depth, static_cast<std::size_t>(viewport[0]) * viewport[1]))
      {
        return;
      }
      for (int j = 0; j < viewport[1]; ++j)
      {
        const int y = std::min(tiled[1] - 1, static_cast<int>((j + 0.5) * dist));
        for (int i = 0; i < viewport[0]; ++i)
        {
          const int x = std::min(tiled[0] - 1, static_cast<int>((i + 0.5) * dist));
          in.Depth[static_cast<std::size_t>(j) * viewport[0] + i] =
            z[static_cast<std::size_t>(y) * tiled[0] + x];
        }
      }
      s.Depth = in.Depth.data();
    }
  }

  const std::size_t nPixels = static_cast<std::size_t>(viewport[0]) * viewport[1];
  if (!SizeBuffer(this, in.Rgba, 4 * nPixels))
  {
    return;
  }
  tetracast::RenderStats stats;
  if (!tetracast::RenderImage(in.Mesh, frame.TF, s, in.Rgba.data(), stats, error))
  {
    vtkErrorMacro("Cannot render: " << error << ".");
    return;
  }
  Internals::StoreStats(this, stats);

  if (ren->GetRenderWindow()->GetAbortRender())
  {
    return;
  }
  if (!SizeBuffer(this, in.Texture, 4 * nPixels))
  {
    return;
  }
  for (std::size_t i = 0; i < 4 * nPixels; ++i)
  {
    const float v = std::min(1.0f, std::max(0.0f, in.Rgba[i]));
    in.Texture[i] = static_cast<unsigned char>(v * 255.0f + 0.5f);
  }
  float depth = -1.0f;
  if (this->IntermixIntersectingGeometry)
  {
    // Draw at the nearest depth of the volume's bounds, as VTK's ray casters do, so opaque
    // geometry in front of the whole volume still hides it.
    double bounds[6];
    vol->GetBounds(bounds);
    vtkMatrix4x4* proj =
      ren->GetActiveCamera()->GetCompositeProjectionTransformMatrix(aspectRatio, -1.0, 1.0);
    double minZ = 1.0;
    for (int k = 0; k < 8; ++k)
    {
      double pIn[4] = { bounds[k & 1], bounds[2 + ((k >> 1) & 1)], bounds[4 + ((k >> 2) & 1)],
        1.0 };
      double pOut[4];
      proj->MultiplyPoint(pIn, pOut);
      if (pOut[3] > 0.0)
      {
        minZ = std::min(minZ, pOut[2] / pOut[3]);
      }
    }
    depth = static_cast<float>(std::max(-1.0, minZ));
  }
  in.Drawer.Draw(ren, viewport, in.Texture.data(), depth, dist != 1.0);

  timer->StopTimer();
  this->TimeToDraw = timer->GetElapsedTime();
}

//------------------------------------------------------------------------------
void vtkTetraRayCastMapper::PrintSelf(ostream& os, vtkIndent indent)
{
  this->Superclass::PrintSelf(os, indent);
  os << indent << "EarlyRayTerminationThreshold: " << this->EarlyRayTerminationThreshold << "\n";
  static const char* modes[] = { "Trapezoid", "StiffAware", "Reference" };
  os << indent << "IntegrationMode: " << modes[this->IntegrationMode] << "\n";
  os << indent << "OpacityConvention: "
     << (this->OpacityConvention == LINEAR ? "Linear" : "Exponential") << "\n";
  os << indent << "SmoothGradients: " << this->SmoothGradients << "\n";
  os << indent << "ImageSampleDistance: " << this->ImageSampleDistance << "\n";
  os << indent << "ImageRefinementTolerance: " << this->ImageRefinementTolerance << "\n";
  os << indent << "InteractiveImageRefinementTolerance: "
     << this->InteractiveImageRefinementTolerance << "\n";
  os << indent << "InteractiveUpdateRate: " << this->InteractiveUpdateRate << "\n";
  os << indent << "LastRenderWasInteractive: " << this->LastRenderWasInteractive << "\n";
  os << indent << "GradientOpacitySpacing: " << this->GradientOpacitySpacing << "\n";
  os << indent << "GradientOpacityScalarRange: " << this->GradientOpacityScalarRange[0] << " "
     << this->GradientOpacityScalarRange[1] << "\n";
  os << indent << "IntermixIntersectingGeometry: " << this->IntermixIntersectingGeometry << "\n";
  os << indent << "SkipEmptySpace: " << this->SkipEmptySpace << "\n";
  os << indent << "NumberOfVisibleTetrahedra: " << this->NumberOfVisibleTetrahedra << "\n";
  os << indent << "NumberOfRays: " << this->NumberOfRays << "\n";
  os << indent << "NumberOfRaysHit: " << this->NumberOfRaysHit << "\n";
  os << indent << "NumberOfTerminatedRays: " << this->NumberOfTerminatedRays << "\n";
  os << indent << "NumberOfStepLimitRays: " << this->NumberOfStepLimitRays << "\n";
  os << indent << "LastRenderSkippedEmptySpace: " << this->LastRenderSkippedEmptySpace << "\n";
  os << indent << "NumberOfCellSteps: " << this->NumberOfCellSteps << "\n";
  os << indent << "NumberOfEntries: " << this->NumberOfEntries << "\n";
  os << indent << "NumberOfLostRays: " << this->NumberOfLostRays << "\n";
  os << indent << "NumberOfRecoveredRays: " << this->NumberOfRecoveredRays << "\n";
  os << indent << "NumberOfInterpolatedPixels: " << this->NumberOfInterpolatedPixels << "\n";
  os << indent << "PreprocessingTime: " << this->PreprocessingTime << "\n";
  os << indent << "PreprocessedMemory: " << this->PreprocessedMemory << "\n";
}
