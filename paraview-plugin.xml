<ServerManagerConfiguration>
  <ProxyGroup name="filters">
    <SourceProxy name="AdaptiveTetrahedralReduction"
                 class="vtkAdaptiveTetrahedralReduction"
                 label="Adaptive Tetrahedral Reduction">
      <Documentation
          short_help="Reduce a volume to an adaptive tetrahedral grid (L2-best linear fit)."
          long_help="Turns image data into a conforming, adaptively refined tetrahedral grid.">
        The volume is split into a coarse Kuhn tetrahedrization of its box, which is refined by
        conforming bisection where a local error estimator says so, and the vertex values are
        the least-squares (L2) best linear approximation of the voxel data (Lürig, Grosso,
        Ertl, Implicit Adaptive Volume Ray-Casting). Refinement stops at the target number of
        tetrahedra, the target relative RMS error or the maximum level, whichever comes first.
      </Documentation>
      <InputProperty name="Input" command="SetInputConnection">
        <ProxyGroupDomain name="groups">
          <Group name="sources"/>
          <Group name="filters"/>
        </ProxyGroupDomain>
        <DataTypeDomain name="input_type">
          <DataType value="vtkImageData"/>
        </DataTypeDomain>
        <InputArrayDomain name="input_array" attribute_type="any" number_of_components="1"/>
        <Documentation>Image data with a one-component point or cell array (cell values are
          samples at the cell centres).</Documentation>
      </InputProperty>
      <StringVectorProperty name="SelectInputScalars"
                            label="Scalars"
                            command="SetInputArrayToProcess"
                            number_of_elements="5"
                            element_types="0 0 0 0 2"
                            animateable="0">
        <ArrayListDomain name="array_list" attribute_type="Scalars"
                         input_domain_name="input_array">
          <RequiredProperties>
            <Property name="Input" function="Input"/>
          </RequiredProperties>
        </ArrayListDomain>
        <Documentation>The point or cell array to approximate (a cell array as samples at the
          cell centres, half a spacing inside the image's box).</Documentation>
      </StringVectorProperty>
      <IntVectorProperty name="TargetNumberOfTetrahedra"
                         command="SetTargetNumberOfTetrahedra"
                         number_of_elements="1"
                         default_values="200000">
        <IntRangeDomain name="range" min="0"/>
        <Documentation>Stop refining at about this many tetrahedra (0: no count
        target).</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="TargetRelativeError"
                            command="SetTargetRelativeError"
                            number_of_elements="1"
                            default_values="0">
        <DoubleRangeDomain name="range" min="0" max="1"/>
        <Documentation>Stop refining once the RMS error divided by the data range is at most
        this (0: no error target).</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="SearchErrorTarget"
                         command="SetSearchErrorTarget"
                         number_of_elements="1"
                         default_values="1"
                         panel_visibility="advanced">
        <BooleanDomain name="bool"/>
        <Documentation>With an error target and no count target: search for the smallest number
        of tetrahedra whose reduction meets the error (a pilot refinement, then a few reductions
        with count targets). Off: refine until the fit meets the target, then optimise that
        mesh, whose error then ends 2-3x below the target with several times the
        cells.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="MaximumLevel"
                         command="SetMaximumLevel"
                         number_of_elements="1"
                         default_values="30">
        <IntRangeDomain name="range" min="0" max="60"/>
        <Documentation>Maximum number of bisection levels below the coarse mesh.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="FitMethod"
                         command="SetFitMethod"
                         number_of_elements="1"
                         default_values="0">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Least squares (L2)"/>
          <Entry value="1" text="Sampling"/>
        </EnumerationDomain>
        <Documentation>How vertex values are computed.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="MeshingStrategy"
                         command="SetMeshingStrategy"
                         number_of_elements="1"
                         default_values="0">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Bisection"/>
          <Entry value="1" text="TetGen Delaunay"/>
        </EnumerationDomain>
        <Documentation>How the mesh is built: conforming bisection of a Kuhn mesh, or
        error-driven vertices tetrahedralized by TetGen.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="OptimizationSweeps"
                         command="SetOptimizationSweeps"
                         number_of_elements="1"
                         default_values="2">
        <IntRangeDomain name="range" min="0" max="10"/>
        <Documentation>Sweeps of data-driven vertex relocation of the final mesh (0: off):
        vertices move so that faces follow edges in the data, each cell keeping at least
        QualityFraction of its shape quality; about 0.5-1 s per sweep for 200,000 tetrahedra of a 256^3
        volume.</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="OptimizationTolerance"
                            command="SetOptimizationTolerance"
                            number_of_elements="1"
                            default_values="0.15"
                            panel_visibility="advanced">
        <DoubleRangeDomain name="range" min="0" max="1"/>
        <Documentation>With flips: the passes of flips and relocation stop once a sweep lowered
        the L2 error by less than this fraction (the next would gain a fraction of that again);
        0 runs all sweeps.</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="FlipRounds"
                         command="SetFlipRounds"
                         number_of_elements="1"
                         default_values="3">
        <IntRangeDomain name="range" min="0" max="10"/>
        <Documentation>Rounds of data-dependent edge flips of the final mesh (0: off), before
        the vertex relocation: groups of two to four cells are re-triangulated (2-3, 3-2, 4-4
        flips) where that lowers the L2 error, each new cell keeping at least QualityFraction
        of the shape quality of the cells it comes from, without growing past the target count; about 1 s
        for 200,000 tetrahedra of a 256^3 volume.</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="CoarseningFraction"
                            command="SetCoarseningFraction"
                            number_of_elements="1"
                            default_values="0.5">
        <DoubleRangeDomain name="range" min="0" max="1"/>
        <Documentation>With a target number of tetrahedra: refine past the target by this
        fraction, then collapse the edges whose removal costs the least error back down to it,
        so that cells move from where conformity put them to where the data needs them (0:
        off). The default lowers the error at equal count by 7-24 % on the CT head and MRI
        data sets (10-24 % and 7-12 % with the default Quality Fraction 0.1), at about
        1.4-2x the reduction time.</Documentation>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="QualityFraction"
                            command="SetQualityFraction"
                            number_of_elements="1"
                            default_values="0.1"
                            panel_visibility="advanced">
        <DoubleRangeDomain name="range" min="0.01" max="1"/>
        <Documentation>The shape bound of the collapses, flips and vertex relocation: every cell
        they make keeps at least this fraction of the mean-ratio quality and of the smallest
        dihedral-angle sine of the bisection cell it comes from. The default 0.1 (dihedral
        angles down to about 3.5 degrees) lowers the error at equal count by 10-18 % on the CT
        head, MRI and Colin27 data sets against 0.5 (angles above about 17 degrees), at about
        1.1-1.25x the reduction time.</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="OptimizationVoxelStride"
                         command="SetOptimizationVoxelStride"
                         number_of_elements="1"
                         default_values="0"
                         panel_visibility="advanced">
        <EnumerationDomain name="enum">
          <Entry value="0" text="automatic"/>
          <Entry value="1" text="every voxel"/>
          <Entry value="2" text="one voxel in 2"/>
          <Entry value="4" text="one voxel in 4"/>
        </EnumerationDomain>
        <Documentation>The voxels the collapses, flips and vertex relocation judge their changes
        by: all of them, or a regular sublattice (the final fit, the errors and the output use all
        voxels). Automatic takes a sublattice only for a volume smooth at the voxel scale (as
        resampled or oversampled ones are) whose cells hold many voxels: Colin27 resampled to
        256^3 and reduced to 200,000 tetrahedra takes about a fifth less time at the same error;
        scans at their native resolution keep every voxel (a sublattice would cost them 1-6 %
        error).</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="FitDrivenRefinement"
                         command="SetFitDrivenRefinement"
                         number_of_elements="1"
                         default_values="1"
                         panel_visibility="advanced">
        <BooleanDomain name="bool"/>
        <Documentation>Refine by the error of the continuous L2 fit (rounds of fit, refine the
        worst cells, refit). Off: by the local best-fit error only (somewhat faster, larger
        error).</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="OmitEmptyCells"
                         command="SetOmitEmptyCells"
                         number_of_elements="1"
                         default_values="0">
        <BooleanDomain name="bool"/>
        <Documentation>Leave out cells where the data lies outside the keep range. The target number of tetrahedra then counts the kept cells only.</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="KeepRange"
                            command="SetKeepRange"
                            number_of_elements="2"
                            default_values="1 1e+299">
        <Documentation>Scalar range of interest for Omit Empty Cells.</Documentation>
        <Hints>
          <PropertyWidgetDecorator type="GenericDecorator" mode="visibility"
                                   property="OmitEmptyCells" value="1"/>
        </Hints>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="RelativeRMSErrorInfo"
                            command="GetRelativeRMSError"
                            information_only="1">
        <SimpleDoubleInformationHelper/>
        <Documentation>RMS error of the fit over all voxels divided by the data range (after
        an update).</Documentation>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="RelativeMaximumErrorInfo"
                            command="GetRelativeMaximumError"
                            information_only="1">
        <SimpleDoubleInformationHelper/>
        <Documentation>Maximum error of the fit divided by the data range.</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="NumberOfLevelsInfo"
                         command="GetNumberOfLevels"
                         information_only="1">
        <SimpleIntInformationHelper/>
        <Documentation>Deepest refinement level reached.</Documentation>
      </IntVectorProperty>
      <Hints>
        <ShowInMenu category="TetraCast"/>
      </Hints>
    </SourceProxy>
  </ProxyGroup>
  <!-- ================================================================== -->
  <!-- The "TetraCast Volume" representation type. ParaView's unstructured volume mappers are a
       fixed list (vtkSIUnstructuredGridVolumeRepresentationProxy), so the plugin adds its own
       representation and registers it as a new representation type of the unstructured-grid and
       image-data composite representations, as ParaView's NVIDIA IndeX plugin does. Properties
       that mean the same as those of ParaView's own representations (colour array, transfer
       functions, lighting coefficients, transform) are shared with them; the TetraCast ones carry
       the prefix "TetraCast" so that they never collide with an existing exposed property. -->
  <ProxyGroup name="representations">
    <RepresentationProxy name="TetraCastVolumeRepresentation"
                         class="vtkTetraCastVolumeRepresentation"
                         processes="client|renderserver|dataserver">
      <Documentation
          short_help="Ray cast a tetrahedral grid with the TetraCast mapper."
          long_help="Volume rendering with vtkTetraRayCastMapper; image data is reduced first.">
        Renders unstructured grids with vtkTetraRayCastMapper (cell-to-cell ray casting through
        the neighbour table, Lürig, Grosso, Ertl). Image data is first reduced to an adaptive
        tetrahedral grid of about Target Number Of Tetrahedra cells (cached: the reduction
        reruns only when the data, the array or a reduction setting changes). The colour array
        must have one component: a point array, or a cell array (rendered constant per cell on
        unstructured grids, reduced as samples at the cell centres on images).
      </Documentation>
      <InputProperty name="Input" command="SetInputConnection">
        <DataTypeDomain name="input_type" composite_data_supported="1">
          <DataType value="vtkUnstructuredGridBase"/>
          <DataType value="vtkImageData"/>
        </DataTypeDomain>
        <InputArrayDomain name="input_array_any"/>
        <Documentation>Set the input to the representation.</Documentation>
      </InputProperty>
      <IntVectorProperty name="Visibility" command="SetVisibility"
                         number_of_elements="1" default_values="1">
        <BooleanDomain name="bool"/>
      </IntVectorProperty>
      <IntVectorProperty name="ForceUseCache" command="SetForceUseCache"
                         number_of_elements="1" default_values="0" is_internal="1">
        <BooleanDomain name="bool"/>
      </IntVectorProperty>
      <DoubleVectorProperty name="ForcedCacheKey" command="SetForcedCacheKey"
                            number_of_elements="1" default_values="none" is_internal="1">
        <DoubleRangeDomain name="range"/>
      </DoubleVectorProperty>
      <StringVectorProperty name="ColorArrayName" command="SetInputArrayToProcess"
                            number_of_elements="5" element_types="0 0 0 0 2"
                            no_custom_default="1">
        <RepresentedArrayListDomain name="array_list" input_domain_name="input_array_any">
          <RequiredProperties>
            <Property name="Input" function="Input"/>
          </RequiredProperties>
        </RepresentedArrayListDomain>
        <Documentation>The point or cell array to render (one component).</Documentation>
      </StringVectorProperty>
      <StringVectorProperty name="Assembly" command="SetActiveAssembly"
                            number_of_elements="1" default_values="Hierarchy"
                            panel_visibility="multiblock_inspector">
        <DataAssemblyListDomain name="data_assembly">
          <RequiredProperties>
            <Property name="Input" function="Input"/>
          </RequiredProperties>
        </DataAssemblyListDomain>
      </StringVectorProperty>
      <StringVectorProperty name="BlockSelectors" command="AddBlockSelector"
                            clean_command="RemoveAllBlockSelectors" repeat_command="1"
                            number_of_elements_per_command="1" number_of_elements="1"
                            default_values="/" panel_visibility="multiblock_inspector">
        <DataAssemblyDomain name="data_assembly">
          <RequiredProperties>
            <Property name="Input" function="Input"/>
            <Property name="Assembly" function="ActiveAssembly"/>
          </RequiredProperties>
        </DataAssemblyDomain>
      </StringVectorProperty>
      <DoubleVectorProperty name="Position" command="SetPosition"
                            number_of_elements="3" default_values="0 0 0">
        <DoubleRangeDomain name="range"/>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="Scale" command="SetScale"
                            number_of_elements="3" default_values="1 1 1">
        <DoubleRangeDomain name="range"/>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="Orientation" command="SetOrientation"
                            number_of_elements="3" default_values="0 0 0">
        <DoubleRangeDomain name="range"/>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="Origin" command="SetOrigin"
                            number_of_elements="3" default_values="0 0 0">
        <DoubleRangeDomain name="range"/>
      </DoubleVectorProperty>
      <IntVectorProperty name="Pickable" command="SetPickable"
                         number_of_elements="1" default_values="1">
        <BooleanDomain name="bool"/>
        <Hints>
          <NoDefault/>
        </Hints>
      </IntVectorProperty>
      <ProxyProperty name="LookupTable" command="SetColor">
        <ProxyGroupDomain name="groups">
          <Group name="transfer_functions"/>
        </ProxyGroupDomain>
      </ProxyProperty>
      <ProxyProperty name="ScalarOpacityFunction" command="SetScalarOpacity">
        <ProxyGroupDomain name="groups">
          <Group name="piecewise_functions"/>
        </ProxyGroupDomain>
      </ProxyProperty>
      <DoubleVectorProperty name="ScalarOpacityUnitDistance"
                            label="Scalar Opacity Unit Distance"
                            command="SetScalarOpacityUnitDistance"
                            number_of_elements="1" default_values="1">
        <BoundsDomain name="bounds" mode="approximate_cell_length">
          <RequiredProperties>
            <Property name="Input" function="Input"/>
          </RequiredProperties>
        </BoundsDomain>
        <Documentation>Distance over which the opacity of the transfer function accumulates
        (vtkVolumeProperty's convention, as in VTK's image ray casters).</Documentation>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="Ambient" command="SetAmbient"
                            number_of_elements="1" default_values="0">
        <DoubleRangeDomain name="range" min="0" max="1"/>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="Diffuse" command="SetDiffuse"
                            number_of_elements="1" default_values="1">
        <DoubleRangeDomain name="range" min="0" max="1"/>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="Specular" command="SetSpecular"
                            number_of_elements="1" default_values="0">
        <DoubleRangeDomain name="range" min="0" max="1"/>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="SpecularPower" command="SetSpecularPower"
                            number_of_elements="1" default_values="100">
        <DoubleRangeDomain name="range" min="0" max="100"/>
      </DoubleVectorProperty>
      <IntVectorProperty name="TetraCastShade" label="Shade" command="SetShade"
                         number_of_elements="1" default_values="0">
        <BooleanDomain name="bool"/>
        <Documentation>Phong shading with the gradient of the linear interpolant (the
        lighting coefficients are those of the Lighting group).</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="TetraCastBlendMode" label="Blend Mode" command="SetBlendMode"
                         number_of_elements="1" default_values="0">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Composite"/>
          <Entry value="1" text="Maximum Intensity"/>
          <Entry value="5" text="Iso-surface"/>
        </EnumerationDomain>
        <Documentation>Composite (emission-absorption), maximum intensity projection (exact on
        linear cells) or iso-surfaces at the Iso Values (hit exactly inside each cell, coloured by
        the colour map and the opacity function at the iso-value).</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="TetraCastIsosurfaceValues" label="Iso Values"
                            command="SetIsosurfaceValue" set_number_command="SetNumberOfIsosurfaces"
                            number_of_elements="0" number_of_elements_per_command="1"
                            repeat_command="1" use_index="1" animateable="1">
        <ArrayRangeDomain name="scalar_range">
          <RequiredProperties>
            <Property name="Input" function="Input"/>
            <Property name="ColorArrayName" function="ArraySelection"/>
          </RequiredProperties>
        </ArrayRangeDomain>
        <Documentation>Iso-values of the Iso-surface blend mode.</Documentation>
        <Hints>
          <PropertyWidgetDecorator type="GenericDecorator" mode="visibility"
                                   property="TetraCastBlendMode" value="5"/>
        </Hints>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="TetraCastEarlyRayTermination"
                            label="Early Ray Termination"
                            command="SetEarlyRayTerminationThreshold"
                            number_of_elements="1" default_values="0.99">
        <DoubleRangeDomain name="range" min="0" max="1"/>
        <Documentation>Stop a ray once its accumulated opacity reaches this value (the paper
        used 0.8); 1 disables early ray termination.</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="TetraCastIntegrationMode" label="Integration"
                         command="SetIntegrationMode"
                         number_of_elements="1" default_values="1">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Trapezoid (paper)"/>
          <Entry value="1" text="Stiff-aware"/>
          <Entry value="2" text="Reference"/>
        </EnumerationDomain>
        <Documentation>How each cell segment of a ray is integrated: the paper's trapezoid rule
        on the transfer function at the faces (fastest), split at the transfer function's nodes
        with the exact optical depth (default), or fine sub-stepping (converged
        reference).</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="TetraCastSkipEmptySpace" label="Skip Empty Space"
                         command="SetSkipEmptySpace"
                         number_of_elements="1" default_values="1">
        <BooleanDomain name="bool"/>
        <Documentation>Rays jump over the cells the transfer function makes invisible (opacity
        zero over the cell's scalar range; for iso-surfaces, no iso value inside) through a
        hierarchy over the visible region's boundary, rebuilt when the opacity function
        changes. Same image; off walks every cell.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="TetraCastSmoothGradients" label="Smooth Gradients"
                         command="SetSmoothGradients"
                         number_of_elements="1" default_values="1">
        <BooleanDomain name="bool"/>
        <Documentation>Shading normals from volume-weighted vertex gradients (on) or the flat
        per-cell gradient (off).</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="TetraCastImageSampleDistance" label="Image Sample Distance"
                            command="SetImageSampleDistance"
                            number_of_elements="1" default_values="1">
        <DoubleRangeDomain name="range" min="0.5" max="8"/>
        <Documentation>One ray per this many pixels along each image axis (1: one ray per
        pixel); larger is faster and blurrier.</Documentation>
      </DoubleVectorProperty>
      <DoubleVectorProperty name="TetraCastImageRefinement"
                            label="Adaptive Image Refinement"
                            command="SetImageRefinementTolerance"
                            number_of_elements="1" default_values="0">
        <DoubleRangeDomain name="range" min="0" max="0.1"/>
        <Documentation>0: one ray per pixel. Otherwise rays are cast on every 4th pixel first,
        then refined; a pixel whose neighbouring rays agree within this tolerance (RGBA,
        premultiplied, 0-1; e.g. 0.008 = 2/255) is interpolated instead of traced. Faster where
        the image is smooth; details narrower than 4 pixels can be missed.</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="TetraCastOpacityConvention" label="Opacity Convention"
                         command="SetOpacityConvention"
                         number_of_elements="1" default_values="0">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Exponential (image mappers)"/>
          <Entry value="1" text="Linear (unstructured integrators)"/>
        </EnumerationDomain>
        <Documentation>Meaning of Scalar Opacity Unit Distance: tau = -ln(1 - alpha) / unit as
        VTK's image ray casters and ParaView's image "Volume" (default), or tau = alpha / unit as
        VTK's unstructured ray integrators.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="TetraCastTargetNumberOfTetrahedra"
                         label="Target Number Of Tetrahedra"
                         command="SetTargetNumberOfTetrahedra"
                         number_of_elements="1" default_values="200000">
        <IntRangeDomain name="range" min="0"/>
        <Documentation>Image data: reduce to about this many tetrahedra (for the whole image;
        each parallel piece gets its share). 0: no count target.</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="TetraCastTargetRelativeError" label="Target Relative Error"
                            command="SetTargetRelativeError"
                            number_of_elements="1" default_values="0">
        <DoubleRangeDomain name="range" min="0" max="1"/>
        <Documentation>Image data: stop refining once the RMS error divided by the data range is
        at most this (0: no error target).</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="TetraCastMaximumLevel" label="Maximum Level"
                         command="SetMaximumLevel"
                         number_of_elements="1" default_values="30">
        <IntRangeDomain name="range" min="0" max="60"/>
        <Documentation>Image data: maximum number of bisection levels.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="TetraCastFitMethod" label="Fit"
                         command="SetFitMethod"
                         number_of_elements="1" default_values="0">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Least squares (L2)"/>
          <Entry value="1" text="Sampling"/>
        </EnumerationDomain>
        <Documentation>Image data: how the vertex values are computed.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="TetraCastUseDataPartitions" label="Use Data Partitions"
                         command="SetUseDataPartitions"
                         number_of_elements="1" default_values="0">
        <BooleanDomain name="bool"/>
        <Documentation>Unstructured data in parallel: keep the pipeline's pieces instead of
        letting the view redistribute the data into sortable regions. Only correct when the pieces
        are convex and do not overlap.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="NumberOfReductionsInfo" command="GetNumberOfReductions"
                         information_only="1">
        <SimpleIntInformationHelper/>
        <Documentation>How often the adaptive reduction of image data actually ran (on the
        first rank); a render that reuses the cached grid leaves it unchanged.</Documentation>
      </IntVectorProperty>
    </RepresentationProxy>

    <Extension name="UnstructuredGridRepresentation">
      <Documentation>Adds the representation type "TetraCast Volume".</Documentation>
      <RepresentationType subproxy="TetraCastVolumeRepresentation" text="TetraCast Volume"/>
      <SubProxy>
        <Proxy name="TetraCastVolumeRepresentation" proxygroup="representations"
               proxyname="TetraCastVolumeRepresentation"/>
        <ShareProperties subproxy="SurfaceRepresentation">
          <Exception name="Input"/>
          <Exception name="Visibility"/>
          <Exception name="Representation"/>
        </ShareProperties>
        <ShareProperties subproxy="VolumeRepresentation">
          <Exception name="Input"/>
          <Exception name="Visibility"/>
          <Exception name="Representation"/>
        </ShareProperties>
        <ExposedProperties>
        <Property name="NumberOfReductionsInfo" exposed_name="TetraCastNumberOfReductions"
                  panel_visibility="never"/>
        <PropertyGroup label="TetraCast Volume">
          <Property name="TetraCastBlendMode"/>
          <Property name="TetraCastIsosurfaceValues"/>
          <Property name="TetraCastShade"/>
          <Property name="TetraCastEarlyRayTermination"/>
          <Property name="TetraCastIntegrationMode"/>
          <Property name="TetraCastSkipEmptySpace"/>
          <Property name="TetraCastSmoothGradients"/>
          <Property name="TetraCastImageSampleDistance"/>
          <Property name="TetraCastImageRefinement" panel_visibility="advanced"/>
          <Property name="ScalarOpacityUnitDistance"
                    exposed_name="TetraCastScalarOpacityUnitDistance"/>
          <Property name="TetraCastOpacityConvention" panel_visibility="advanced"/>
          <Property name="TetraCastUseDataPartitions" panel_visibility="advanced"/>
          <Hints>
            <PropertyWidgetDecorator type="GenericDecorator" mode="visibility"
                                     property="Representation" value="TetraCast Volume"/>
          </Hints>
        </PropertyGroup>
        </ExposedProperties>
      </SubProxy>
    </Extension>

    <Extension name="UniformGridRepresentation">
      <Documentation>Adds the representation type "TetraCast Volume": the image is reduced to an
      adaptive tetrahedral grid first (cached), then ray cast.</Documentation>
      <RepresentationType subproxy="TetraCastVolumeRepresentation" text="TetraCast Volume"/>
      <SubProxy>
        <Proxy name="TetraCastVolumeRepresentation" proxygroup="representations"
               proxyname="TetraCastVolumeRepresentation"/>
        <ShareProperties subproxy="SurfaceRepresentation">
          <Exception name="Input"/>
          <Exception name="Visibility"/>
          <Exception name="Representation"/>
        </ShareProperties>
        <ShareProperties subproxy="VolumeRepresentation">
          <Exception name="Input"/>
          <Exception name="Visibility"/>
          <Exception name="Representation"/>
        </ShareProperties>
        <ExposedProperties>
        <Property name="NumberOfReductionsInfo" exposed_name="TetraCastNumberOfReductions"
                  panel_visibility="never"/>
        <PropertyGroup label="TetraCast Volume">
          <Property name="TetraCastBlendMode"/>
          <Property name="TetraCastIsosurfaceValues"/>
          <Property name="TetraCastShade"/>
          <Property name="TetraCastEarlyRayTermination"/>
          <Property name="TetraCastIntegrationMode"/>
          <Property name="TetraCastSkipEmptySpace"/>
          <Property name="TetraCastSmoothGradients"/>
          <Property name="TetraCastImageSampleDistance"/>
          <Property name="TetraCastImageRefinement" panel_visibility="advanced"/>
          <Property name="ScalarOpacityUnitDistance"
                    exposed_name="TetraCastScalarOpacityUnitDistance"/>
          <Property name="TetraCastOpacityConvention" panel_visibility="advanced"/>
          <Property name="TetraCastTargetNumberOfTetrahedra"/>
          <Property name="TetraCastTargetRelativeError" panel_visibility="advanced"/>
          <Property name="TetraCastMaximumLevel" panel_visibility="advanced"/>
          <Property name="TetraCastFitMethod" panel_visibility="advanced"/>
          <Hints>
            <PropertyWidgetDecorator type="GenericDecorator" mode="visibility"
                                     property="Representation" value="TetraCast Volume"/>
          </Hints>
        </PropertyGroup>
        </ExposedProperties>
      </SubProxy>
    </Extension>
  </ProxyGroup>
</ServerManagerConfiguration>
